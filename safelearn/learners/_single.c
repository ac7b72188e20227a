/* One pose of the learned IK in C: learners/single.py's algorithm, step for step.
 *
 * Why C: for one pose the Python path's cost is the interpreter's and numpy's per-call
 * overhead (about 150-200 us for a dozen trig evaluations and the 3 x 3 algebra around
 * them), not arithmetic (a few thousand multiply-adds). This file runs the same closed-form
 * starts, their order, the same Gauss-Newton steps, damping, trust region, projection and
 * stopping rule, the same tests of the result, for a trig model of one degree in each of
 * its three inputs. learners/single.py packs the model's constants once (SinglePose.of)
 * and calls solve(); it keeps its Python path for every other model and when this module
 * did not build. tests/test_single_pose.py checks both give the same solutions.
 *
 * consts (doubles), in the order single.py's SinglePose._pack packs them:
 *   0 D, 1 sigma1, 2 sigma4, 3 sigma5, 4 a1, 5 a2, 6 d1, 7 z1, 8 rho, 9 beta,
 *   10..15 joint offsets, 16 cos alpha6, 17 sin alpha6, 18..26 R03(theta0)^T,
 *   27..29 v, 30..50 theta axes, 51..71 nu axes (per joint: lo, hi, centre, low, high,
 *   mid, half), 72..74 F's centre, 75..77 G's centre, 78 tol_mm, 79 tol_ori,
 *   80 number of orientation components, 81..89 those components,
 *   90 GN_STEPS, 91 MAX_STEP, 92 SMALL_STEP, 93 SMALL_STEP_THETA, 94 VALLEY,
 *   95 VALLEY_SAMPLES, 96 the valley's sign.
 * Coefficients (p^3 x m, row-major, p = 2D + 1): F's wrist point (m = 3), all of F
 * (m = 12), G's normal and approach columns (m = 6, WRIST_C), all of G (m = 9).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define NCONST 97
#define MAXP 11        /* degree <= 5 */
#define MAXM 12
#define TWO_PI 6.283185307179586
#define MAX_SAMPLES 9  /* valley samples per wrist start (starts[], more[] below) */

typedef struct {
    const double *c;
    const double *fpos, *fall, *gw, *gall;
    int D, p;
} Model;

static const int WRIST_C[6] = {0, 3, 6, 2, 5, 8};

/* features and derivatives of one axis: 1, cos u, sin u, cos 2u, sin 2u, ... */
static void features(double u, int D, double *F, double *dF) {
    F[0] = 1.0;
    dF[0] = 0.0;
    for (int k = 1; k <= D; k++) {
        double c = cos(k * u), s = sin(k * u);
        F[2 * k - 1] = c;
        F[2 * k] = s;
        dF[2 * k - 1] = -k * s;
        dF[2 * k] = k * c;
    }
}

/* value (m) and, with d != NULL, the derivatives d[0..2] (m each) at s (3) */
static void jet(const Model *M, const double *coef, int m, const double *centre,
                const double *s, double *val, double (*d)[MAXM]) {
    int p = M->p;
    double F[3][MAXP], dF[3][MAXP];
    for (int j = 0; j < 3; j++) features(s[j] - centre[j], M->D, F[j], dF[j]);
    for (int o = 0; o < m; o++) {
        val[o] = 0.0;
        if (d) d[0][o] = d[1][o] = d[2][o] = 0.0;
    }
    for (int i = 0; i < p; i++) {
        for (int j = 0; j < p; j++) {
            double a = F[0][i] * F[1][j], b = dF[0][i] * F[1][j], c = F[0][i] * dF[1][j];
            for (int l = 0; l < p; l++) {
                const double *row = coef + (size_t)((i * p + j) * p + l) * m;
                double w = a * F[2][l];
                if (d) {
                    double w0 = b * F[2][l], w1 = c * F[2][l], w2 = a * dF[2][l];
                    for (int o = 0; o < m; o++) {
                        val[o] += w * row[o];
                        d[0][o] += w0 * row[o];
                        d[1][o] += w1 * row[o];
                        d[2][o] += w2 * row[o];
                    }
                } else {
                    for (int o = 0; o < m; o++) val[o] += w * row[o];
                }
            }
        }
    }
}

/* single.py's _solve3: Cramer's rule */
static void solve3(const double A[3][3], const double b[3], double x[3]) {
    double a = A[0][0], b_ = A[0][1], c = A[0][2], d = A[1][0], e = A[1][1], f = A[1][2];
    double g = A[2][0], h = A[2][1], i = A[2][2];
    double co0 = e * i - f * h, co1 = f * g - d * i, co2 = d * h - e * g;
    double det = a * co0 + b_ * co1 + c * co2;
    x[0] = (b[0] * co0 + b[1] * (c * h - b_ * i) + b[2] * (b_ * f - c * e)) / det;
    x[1] = (b[0] * co1 + b[1] * (a * i - c * g) + b[2] * (c * d - a * f)) / det;
    x[2] = (b[0] * co2 + b[1] * (b_ * g - a * h) + b[2] * (a * e - b_ * d)) / det;
}

/* single.py's _gauss_newton. target (k) on the outputs matched (coefficients cm, k of
 * them); the final value uses ca (all ma outputs). Returns the residual (INFINITY when
 * not converged); s is updated, value (ma) and the last Jacobian rows jac (3 x k) set. */
static double gauss_newton(const Model *M, const double *cm, int k, const double *ca,
                           int ma, const double *centre, const double *target,
                           const int *outputs, double *s, const double *axes, double small,
                           double *value, double (*jac)[MAXM]) {
    const double *c = M->c;
    int steps = (int)c[90];
    double max_step = c[91];
    double moved = INFINITY;
    double v[MAXM];
    for (int it = 0; it < steps; it++) {
        jet(M, cm, k, centre, s, v, jac);
        double A[3][3], g[3];
        for (int a = 0; a < 3; a++) {
            for (int b = 0; b < 3; b++) {
                double sum = 0.0;
                for (int o = 0; o < k; o++) sum += jac[a][o] * jac[b][o];
                A[a][b] = sum;
            }
            double sum = 0.0;
            for (int o = 0; o < k; o++) sum += jac[a][o] * (v[o] - target[o]);
            g[a] = -sum;
        }
        double damp = 1e-12 * (A[0][0] + A[1][1] + A[2][2]) + 1e-300;
        for (int a = 0; a < 3; a++) A[a][a] += damp;
        double dx[3];
        solve3(A, g, dx);
        double size = fmax(fabs(dx[0]), fmax(fabs(dx[1]), fabs(dx[2])));
        double scale = size > max_step ? max_step / size : 1.0;
        moved = 0.0;
        for (int j = 0; j < 3; j++) {
            double lo = axes[7 * j], hi = axes[7 * j + 1];
            double x = fmin(fmax(s[j] + dx[j] * scale, lo), hi);
            moved = fmax(moved, fabs(x - s[j]));
            s[j] = x;
        }
        if (moved <= small) break;
    }
    jet(M, ca, ma, centre, s, value, NULL);
    double res = 0.0;
    for (int o = 0; o < k; o++) {
        double e = value[outputs[o]] - target[o];
        res += e * e;
    }
    return moved <= small ? sqrt(res) : INFINITY;
}

/* single.py's _ranked: wrapped, within the slack, nearest the middle first (by_score;
 * else in the order given), clipped */
static int ranked(const double (*starts)[3], int n, const double *axes, int by_score,
                  double (*out)[3]) {
    double score[32];
    int order[32], kept = 0;
    double q[32][3];
    for (int b = 0; b < n; b++) {
        double sc = 0.0;
        int near = 1;
        for (int j = 0; j < 3; j++) {
            const double *ax = axes + 7 * j;
            double x = starts[b][j];
            x += TWO_PI * nearbyint((ax[2] - x) / TWO_PI);
            if (!(ax[3] <= x && x <= ax[4])) { near = 0; break; }
            if (by_score) sc += ((x - ax[5]) / ax[6]) * ((x - ax[5]) / ax[6]);
            q[b][j] = x < ax[0] ? ax[0] : (x > ax[1] ? ax[1] : x);
        }
        if (!near) continue;
        int at = kept++;
        while (at > 0 && score[at - 1] > sc) {  /* insertion: ties keep their order */
            score[at] = score[at - 1];
            order[at] = order[at - 1];
            at--;
        }
        score[at] = sc;
        order[at] = b;
    }
    for (int i = 0; i < kept; i++)
        for (int j = 0; j < 3; j++) out[i][j] = q[order[i]][j];
    return kept;
}

static int inside(const double *s, const double *axes) {
    for (int j = 0; j < 3; j++)
        if (!(axes[7 * j] - 1e-12 <= s[j] && s[j] <= axes[7 * j + 1] + 1e-12)) return 0;
    return 1;
}

static void matmul3(const double A[3][3], const double B[3][3], double C[3][3]) {
    for (int r = 0; r < 3; r++)
        for (int k = 0; k < 3; k++)
            C[r][k] = A[r][0] * B[0][k] + A[r][1] * B[1][k] + A[r][2] * B[2][k];
}

/* single.py's _polar: two rounds of (M + M^-T) / 2 */
static void polar(double M[3][3]) {
    for (int it = 0; it < 2; it++) {
        double a = M[0][0], b = M[0][1], c = M[0][2], d = M[1][0], e = M[1][1], f = M[1][2];
        double g = M[2][0], h = M[2][1], i = M[2][2];
        double co[3][3] = {{e * i - f * h, f * g - d * i, d * h - e * g},
                           {c * h - b * i, a * i - c * g, b * g - a * h},
                           {b * f - c * e, c * d - a * f, a * e - b * d}};
        double det = a * co[0][0] + b * co[0][1] + c * co[0][2];
        for (int r = 0; r < 3; r++)
            for (int k = 0; k < 3; k++) M[r][k] = (M[r][k] + co[r][k] / det) / 2;
    }
}

/* analytic.ClosedForm.position_one */
static void position(const double *c, const double *x, double out[4][3]) {
    static const int ARM[4] = {1, 1, -1, -1}, ELBOW[4] = {1, -1, 1, -1};
    double s1 = c[1], a1 = c[4], a2 = c[5], d1 = c[6], z1 = c[7], rho = c[8], beta = c[9];
    double h = sqrt(fmax(x[0] * x[0] + x[1] * x[1] - z1 * z1, 0.0));
    double az = atan2(x[1], x[0]), y1 = (x[2] - d1) / s1;
    for (int b = 0; b < 4; b++) {
        double rr = ARM[b] * h;
        double t1 = az - atan2(-s1 * z1, rr);
        double x1 = rr - a1;
        double cos_g = (x1 * x1 + y1 * y1 - a2 * a2 - rho * rho) / (2 * a2 * rho);
        double gamma = ELBOW[b] * acos(fmin(fmax(cos_g, -1.0), 1.0));
        double t2 = atan2(y1, x1) - atan2(rho * sin(gamma), a2 + rho * cos(gamma));
        out[b][0] = t1 - c[10];
        out[b][1] = t2 - c[11];
        out[b][2] = gamma - beta - c[12];
    }
}

/* analytic.ClosedForm.wrist_one */
static void wrist(const double *c, const double R[3][3], double out[2][3]) {
    double s4 = c[2], s5 = c[3], ca = c[16], sa = c[17];
    double w02 = R[0][1] * -sa + R[0][2] * ca, w12 = R[1][1] * -sa + R[1][2] * ca;
    double w22 = R[2][1] * -sa + R[2][2] * ca, w20 = R[2][0];
    double w21 = R[2][1] * ca + R[2][2] * sa;
    double hyp = hypot(w02, w12);
    for (int b = 0; b < 2; b++) {
        double w = b == 0 ? 1.0 : -1.0;
        out[b][0] = atan2(s5 * w * w12, s5 * w * w02) - c[13];
        out[b][1] = atan2(w * hyp, -s4 * s5 * w22) - c[14];
        out[b][2] = atan2(-s4 * w * w21, s4 * w * w20) - c[15];
    }
}

/* single.py's _valley */
static int valley(const double *c, const double (*starts)[3], int n, double (*out)[3]) {
    const double *nu = c + 51;
    double sig = c[96], o5 = c[14];
    int samples = (int)c[95], kept = 0;
    double lo4 = nu[0], hi4 = nu[1], lo6 = nu[14], hi6 = nu[15], centre6 = (lo6 + hi6) / 2;
    double t[2][3];
    int near = 0;
    for (int b = 0; b < n; b++) {
        if (fabs(sin(starts[b][1] + o5)) >= c[94]) continue;
        for (int j = 0; j < 3; j++) {
            double x = starts[b][j];
            t[near][j] = x + TWO_PI * nearbyint((nu[7 * j + 2] - x) / TWO_PI);
        }
        near++;
    }
    /* the middle sample first, then outwards (newton.VALLEY_ORDER), each for every start */
    for (int r = 0; r < samples; r++) {
        int half = r / 2 + (r % 2), j = (samples - 1) / 2 + (r % 2 ? -half : half);
        if (samples % 2 == 0) j = r % 2 ? samples / 2 + r / 2 : samples / 2 - 1 - r / 2;
        double a = lo4 + (hi4 - lo4) * j / (samples - 1);
        for (int b = 0; b < near; b++) {
            double bb = sig * a - (sig * t[b][0] - t[b][2]);
            bb += TWO_PI * nearbyint((centre6 - bb) / TWO_PI);
            if (lo6 <= bb && bb <= hi6) {
                out[kept][0] = a;
                out[kept][1] = t[b][1];
                out[kept][2] = bb;
                kept++;
            }
        }
    }
    return kept;
}

static int sign_of(double x) { return (x > 0) - (x < 0); }

/* single.py's SinglePose.solve. Returns 1 with q, residuals and branch set, 0 if none. */
static int solve_pose(const Model *M, const double *T, double q[6], double *res_mm,
                      double *res_ori, int branch[2]) {
    const double *c = M->c;
    double R[3][3], xs[3];
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) R[i][j] = T[4 * i + j];
        xs[i] = T[4 * i + 3] - (R[i][0] * c[27] + R[i][1] * c[28] + R[i][2] * c[29]);
    }
    double pos[4][3], th_starts[4][3];
    position(c, xs, pos);
    int n_th = ranked((const double (*)[3])pos, 4, c + 30, 1, th_starts);
    static const int POS[3] = {0, 1, 2};
    int ncomp = (int)c[80];
    double r03t[3][3];
    for (int i = 0; i < 9; i++) r03t[i / 3][i % 3] = c[18 + i];
    for (int t = 0; t < n_th; t++) {
        double th[3] = {th_starts[t][0], th_starts[t][1], th_starts[t][2]};
        double f_val[MAXM], J[3][MAXM];
        double res_m = gauss_newton(M, M->fpos, 3, M->fall, 12, c + 72, xs, POS, th, c + 30,
                                    c[93], f_val, J);
        if (res_m * 1e3 > c[78] || !inside(th, c + 30)) continue;
        double om[3][3], target0[3][3], R36[3][3], flat[9], tw[6];
        for (int i = 0; i < 9; i++) om[i / 3][i % 3] = f_val[3 + i];
        polar(om);
        matmul3(om, (const double (*)[3])R, target0);
        for (int i = 0; i < 9; i++) flat[i] = target0[i / 3][i % 3];
        for (int i = 0; i < 6; i++) tw[i] = flat[WRIST_C[i]];
        matmul3((const double (*)[3])r03t, (const double (*)[3])target0, R36);
        double wr[2][3], starts[2 + 2 * MAX_SAMPLES][3], more[2 * MAX_SAMPLES][3];
        wrist(c, (const double (*)[3])R36, wr);
        int n = ranked((const double (*)[3])wr, 2, c + 51, 1, starts);
        int n_v = valley(c, (const double (*)[3])wr, 2, more);
        n += ranked((const double (*)[3])more, n_v, c + 51, 0, starts + n);
        for (int w = 0; w < n; w++) {
            double nu[3] = {starts[w][0], starts[w][1], starts[w][2]};
            double g_val[MAXM], Jg[3][MAXM];
            double res9 = gauss_newton(M, M->gw, 6, M->gall, 9, c + 75, tw, WRIST_C, nu,
                                       c + 51, c[92], g_val, Jg);
            double ro = 0.0;
            for (int i = 0; i < ncomp; i++) {
                int k = (int)c[81 + i];
                ro += (g_val[k] - flat[k]) * (g_val[k] - flat[k]);
            }
            ro = sqrt(ro);
            if (ro > c[79] || isinf(res9) || !inside(nu, c + 51)) continue;
            double det = J[0][0] * (J[1][1] * J[2][2] - J[1][2] * J[2][1])
                         - J[0][1] * (J[1][0] * J[2][2] - J[1][2] * J[2][0])
                         + J[0][2] * (J[1][0] * J[2][1] - J[1][1] * J[2][0]);
            for (int j = 0; j < 3; j++) {
                q[j] = th[j];
                q[3 + j] = nu[j];
            }
            *res_mm = res_m * 1e3;
            *res_ori = ro;
            branch[0] = sign_of(det);
            branch[1] = sign_of(sin(nu[1]));
            return 1;
        }
    }
    return 0;
}

/* a float64 buffer of ``count`` values (a multiple of -count when negative) */
static int get(PyObject *obj, Py_buffer *view, Py_ssize_t count, const char *name, int flags) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | flags) < 0) return 0;
    Py_ssize_t n = view->len / (Py_ssize_t)sizeof(double);
    int fits = count >= 0 ? n == count : n % -count == 0;
    int is_double = view->format == NULL || strcmp(view->format, "d") == 0
                    || strcmp(view->format, "<d") == 0 || strcmp(view->format, "=d") == 0;
    if (view->itemsize != sizeof(double) || !is_double || !fits) {
        PyErr_Format(PyExc_ValueError, "%s: expected %s%zd float64 values", name,
                     count > 0 ? "" : "a multiple of ", count > 0 ? count : -count);
        PyBuffer_Release(view);
        return 0;
    }
    return 1;
}

/* the model's buffers o[0..4] into b[0..4] (*got counts those held) and M */
static int open_model(PyObject **o, Py_buffer *b, int *got, Model *M) {
    if (!get(o[0], &b[0], NCONST, "consts", 0)) return 0;
    *got = 1;
    const double *c = (const double *)b[0].buf;
    int D = (int)c[0], p = 2 * D + 1;
    if (D < 1 || p > MAXP) {
        PyErr_SetString(PyExc_ValueError, "degree out of range");
        return 0;
    }
    /* the fixed arrays below: at most 9 valley samples per wrist start, 9 components */
    int fine = c[95] >= 2 && c[95] <= MAX_SAMPLES && c[80] >= 1 && c[80] <= 9 && c[90] >= 1;
    for (int i = 0; fine && i < (int)c[80]; i++) fine = c[81 + i] >= 0 && c[81 + i] <= 8;
    if (!fine) {  /* written so that NaN fails too */
        PyErr_SetString(PyExc_ValueError, "consts: samples, components or steps out of range");
        return 0;
    }
    Py_ssize_t p3 = (Py_ssize_t)p * p * p;
    static const char *names[4] = {"f wrist-point coefficients", "f coefficients",
                                   "g wrist coefficients", "g coefficients"};
    Py_ssize_t sizes[4] = {p3 * 3, p3 * 12, p3 * 6, p3 * 9};
    for (int i = 0; i < 4; i++) {
        if (!get(o[i + 1], &b[i + 1], sizes[i], names[i], 0)) return 0;
        (*got)++;
    }
    Model m = {c, b[1].buf, b[2].buf, b[3].buf, b[4].buf, D, p};
    *M = m;
    return 1;
}

static PyObject *py_solve(PyObject *self, PyObject *args) {
    PyObject *o[6];
    if (!PyArg_ParseTuple(args, "OOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5]))
        return NULL;
    Py_buffer b[6];
    int got = 0;
    PyObject *out = NULL;
    Model M;
    if (open_model(o, b, &got, &M) && get(o[5], &b[5], 16, "T", 0)) {
        got++;
        double q[6], res_mm, res_ori;
        int branch[2] = {0, 0};
        if (solve_pose(&M, (const double *)b[5].buf, q, &res_mm, &res_ori, branch)) {
            out = Py_BuildValue("((dddddd)ddii)", q[0], q[1], q[2], q[3], q[4], q[5], res_mm,
                                res_ori, branch[0], branch[1]);
        } else {
            Py_INCREF(Py_None);
            out = Py_None;
        }
    }
    for (int i = 0; i < got; i++) PyBuffer_Release(&b[i]);
    return out;
}

/* solve_many(consts, f_pos, f_all, g_wrist, g_all, T (n x 16), out (n x 11)): every pose
 * in turn, each row of out = q (6), res_mm, res_ori, branch (2), solved (1 or 0). */
static PyObject *py_solve_many(PyObject *self, PyObject *args) {
    PyObject *o[7];
    if (!PyArg_ParseTuple(args, "OOOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6]))
        return NULL;
    Py_buffer b[7];
    int got = 0;
    PyObject *result = NULL;
    Model M;
    if (open_model(o, b, &got, &M) && get(o[5], &b[5], -16, "T", 0)) {
        got++;
        Py_ssize_t n = b[5].len / (Py_ssize_t)(16 * sizeof(double));
        if (get(o[6], &b[6], n * 11, "out", PyBUF_WRITABLE)) {
            got++;
            const double *T = (const double *)b[5].buf;
            double *out = (double *)b[6].buf;
            Py_BEGIN_ALLOW_THREADS
            for (Py_ssize_t k = 0; k < n; k++) {
                double *row = out + 11 * k;
                int branch[2] = {0, 0};
                int ok = solve_pose(&M, T + 16 * k, row, row + 6, row + 7, branch);
                row[8] = branch[0];
                row[9] = branch[1];
                row[10] = ok;
            }
            Py_END_ALLOW_THREADS
            Py_INCREF(Py_None);
            result = Py_None;
        }
    }
    for (int i = 0; i < got; i++) PyBuffer_Release(&b[i]);
    return result;
}

static PyMethodDef methods[] = {
    {"solve", py_solve, METH_VARARGS,
     "solve(consts, f_pos, f_all, g_wrist, g_all, T) -> ((q1..q6), res_mm, res_ori, "
     "branch_theta, branch_nu) or None: learners/single.py's one-pose IK."},
    {"solve_many", py_solve_many, METH_VARARGS,
     "solve_many(consts, f_pos, f_all, g_wrist, g_all, T (n x 16), out (n x 11)): every "
     "pose by solve(); out rows: q (6), res_mm, res_ori, branch (2), solved."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_single", NULL, -1, methods};

PyMODINIT_FUNC PyInit__single(void) { return PyModule_Create(&module); }
