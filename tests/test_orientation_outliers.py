"""One bad orientation reading: every component of every reading is checked against the
others (learners/fitting.py), a flagged one is measured again, and what one that passed
can do is in the certificates' bound (certificates.py)."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from safelearn.basis import TrigModel
from safelearn.errors import InputError, OutlierReading
from safelearn.learners.fitting import (
    CHI3_997,
    OMEGA0_C,
    OUTLIER_SIGMAS,
    check_repeats,
    check_rotations,
    undetected_reading_error,
)
from safelearn.learners.functions import NominalNu, NominalTheta
from safelearn.records import Record
from safelearn.rotation import geodesic, project_so3
from safelearn.sim.faults import FaultyArm, parse_fault

FLOOR = 1e-4  # rad


def _grids(puma, n: int = 4):
    """F (wrist point and Omega0's nine elements) on a theta grid, G on a nu grid, of the
    rigid arm: degree 1 on n knots per axis, more knots than coefficients."""
    g = np.linspace(-1.0, 1.0, n)
    theta = np.stack(np.meshgrid(g, g - 1.0, g * 0.5, indexing="ij"), -1).reshape(-1, 3)
    nu = np.stack(np.meshgrid(g, g * 0.8 + 1.2, g, indexing="ij"), -1).reshape(-1, 3)
    theta0 = np.array([0.0, -1.0, 0.0])
    F = NominalTheta(puma, theta0).value(theta)
    G = NominalNu(puma, theta0).value(nu)
    return theta, F, nu, G


def _fits(theta, F, nu, G):
    lo, hi = np.full(3, -np.pi), np.full(3, np.pi)
    return TrigModel.fit(theta, F, 1, lo, hi), TrigModel.fit(nu, G, 1, lo, hi)


def _turned(M9: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Nine rotation elements turned by the rotation vector ``vec`` (base frame)."""
    return (Rotation.from_rotvec(vec).as_matrix() @ M9.reshape(3, 3)).ravel()


def _check(theta, F, nu, G):
    f, g = _fits(theta, F, nu, G)
    return f, g, check_rotations(f, theta, F, OMEGA0_C, np.arange(len(theta)),
                                 np.arange(len(theta)), g, nu, G, np.arange(len(nu)),
                                 np.arange(len(nu)) + 1000, FLOOR)


def test_a_clean_campaign_passes_the_orientation_check(puma):
    theta, F, nu, G = _grids(puma)
    _, _, chk = _check(theta, F, nu, G)
    assert chk.sigma_rad == FLOOR  # noise-free: the floor
    assert chk.theta_loo_rad.max() < 1e-9 and chk.nu_loo_rad.max() < 1e-9


@pytest.mark.parametrize("grid", ["theta", "nu"])
def test_an_orientation_outlier_is_flagged_and_one_below_is_bounded(puma, rng, grid):
    """One reading's orientation turned (its position untouched) just over what the check
    flags: OutlierReading names it, in rad; just under: the fitted rotation moves no more
    than the one-bad-reading term allows, anywhere (and the term is not vacuous)."""
    theta, F, nu, G = _grids(puma)
    at = rng.uniform(-1.0, 1.0, (200, 3))
    f0, g0 = _fits(theta, F, nu, G)
    h = (f0.leverage(theta) if grid == "theta" else g0.leverage(nu))
    worst = 0.0
    for i in rng.choice(len(h), 6, replace=False):
        vec = rng.normal(size=3)
        vec *= OUTLIER_SIGMAS * FLOOR / np.sqrt(1 - h[i]) / np.linalg.norm(vec)
        for scale, caught in ((0.95, False), (1.05, True)):
            F2, G2 = F.copy(), G.copy()
            if grid == "theta":
                F2[i, 3:] = _turned(F[i, 3:], scale * vec)
            else:
                G2[i] = _turned(G[i], scale * vec)
            if caught:
                with pytest.raises(OutlierReading) as info:
                    _check(theta, F2, nu, G2)
                assert info.value.role == grid and info.value.unit == "rad"
                assert info.value.record == (i if grid == "theta" else 1000 + i)
                assert "in orientation" in str(info.value) and " rad " in str(info.value)
                continue
            f, g, chk = _check(theta, F2, nu, G2)
            if grid == "theta":
                moved = geodesic(project_so3(f.value(at)[:, 3:].reshape(-1, 3, 3)),
                                 project_so3(f0.value(at)[:, 3:].reshape(-1, 3, 3)))
                bound = undetected_reading_error(f, theta, chk.theta_loo_rad, chk.sigma_rad,
                                                 at)
            else:
                moved = geodesic(project_so3(g.value(at).reshape(-1, 3, 3)),
                                 project_so3(g0.value(at).reshape(-1, 3, 3)))
                bound = undetected_reading_error(g, nu, chk.nu_loo_rad, chk.sigma_rad, at)
            assert np.all(moved <= bound)
            worst = max(worst, float((moved / bound).max()))
    assert worst > 0.3


def test_an_interpolated_grid_leaves_its_orientations_unchecked_and_the_term_unbounded(puma):
    """With as many knots as coefficients (3 per axis, degree 1) the fit passes through
    every reading: nothing is flagged, and the term for what one could do is huge (the
    certificate refuses): the plan must read such a grid's knots twice."""
    theta, F, nu, G = _grids(puma, n=3)
    G2 = G.copy()
    G2[4] = _turned(G[4], np.array([0.0, 0.0, 5e-3]))
    f, g, chk = _check(theta, F, nu, G2)
    term = undetected_reading_error(g, nu, chk.nu_loo_rad, chk.sigma_rad, nu[:3] + 0.1)
    assert term.min() > 1.0  # rad: certified for nothing


def test_validation_repeats_are_checked_in_orientation(puma):
    q = np.array([0.1, -1.0, 0.3, 0.2, 0.9, 0.1])
    T = puma.fk(q[None])[0]
    recs = [Record("validation", 0, q, T[:3, 3].copy(), T[:3, :3].copy()) for _ in range(3)]
    check_repeats(recs, 1e-4, FLOOR)
    turned = Rotation.from_rotvec([0.0, 2e-3, 0.0]).as_matrix() @ T[:3, :3]
    recs[1] = Record("validation", 0, q, T[:3, 3].copy(), turned)
    check_repeats(recs, 1e-4)  # the positions alone: nothing to see
    with pytest.raises(OutlierReading) as info:
        check_repeats(recs, 1e-4, FLOOR)
    assert info.value.record == 1 and info.value.unit == "rad"
    # at the threshold's edge: 6 sigma * sqrt(1.5) for three readings
    assert info.value.threshold_m == pytest.approx(OUTLIER_SIGMAS * FLOOR * np.sqrt(1.5))
    assert CHI3_997 < OUTLIER_SIGMAS


def test_an_orientation_fault_turns_the_reading_only(puma):
    from safelearn.sim.arm import SimulatedArm

    f = parse_fault("outlier:1:0,0,0:0.002,0,-0.001")
    assert np.allclose(f.turn, [0.002, 0.0, -0.001]) and not f.value.any()
    arm = FaultyArm(SimulatedArm(puma), [f])
    q = np.array([0.1, -1.0, 0.3, 0.2, 0.9, 0.1])
    a, b = arm.move(q), arm.move(q)
    assert np.allclose(a.position, b.position, atol=1e-15)
    assert geodesic(a.rotation[None], b.rotation[None])[0] == pytest.approx(
        np.linalg.norm([0.002, 0.0, -0.001]), rel=1e-9)
    assert np.allclose(arm.move(q).rotation, a.rotation, atol=1e-15)  # once only
    for bad in ("outlier:1:0,0,0:4,0,0", "outlier:1:0,0,0:1,2", "outlier:1:0,0,0:x,0,0",
                "outlier:1:0,0,0:0,0,0:1"):
        with pytest.raises(InputError, match="--fault"):
            parse_fault(bad)


def _command_of(plan_path, role: str, k: int) -> int:
    p = json.loads(plan_path.read_text())
    seen = [m for m, i in enumerate(p["sample_of"]) if i >= 0
            and p["samples"][i]["role"] == role]
    return seen[k]


@pytest.mark.parametrize("role,k", [("theta", 30), ("nu", 20)])
def test_relearn_measures_an_orientation_outlier_again_and_certifies_truly(
        station_run, tmp_path, capsys, role, k):
    """The station campaign with one reading's orientation turned by 2e-3 rad (position
    untouched), at a theta- or a nu-grid reading: the fit flags it, it is measured again,
    and the tasks the model is certified for succeed on the drifted arm, within their
    bounds; without the check this fault made sixteen false certificates."""
    from safelearn.cli import main

    plan_path = station_run.parent / "plan.json"
    m = _command_of(plan_path, role, k)
    run = tmp_path / "run"
    assert main(["relearn", "--plan", str(plan_path), "--deformation",
                 "puma560_drift_geometric", "--out", str(run), "--fault",
                 f"outlier:{m}:0,0,0:0.002,0,0"]) == 0
    s = json.loads((run / "summary.json").read_text())
    # the turned reading is measured again, and at most its nu reference besides (the
    # reference of the theta readings at its wrist comes first when two of them are flagged:
    # a bad reference would turn them alike)
    plan = json.loads(plan_path.read_text())
    turned = plan["samples"][plan["sample_of"][m]]
    again = [(x["role"], x["knot"], x["q"]) for x in map(json.loads, (run / "journal.jsonl")
                                                         .read_text().splitlines())
             if x.get("type") == "remeasure"]
    assert s["measured_again"] == len(again) and again[-1][:2] == (role, turned["knot"])
    if len(again) == 2:
        assert role == "theta" and again[0][0] == "nu"
        assert np.allclose(again[0][2][3:], turned["q"][3:])  # at the turned reading's wrist
    assert len(again) <= 2
    assert s["simulated_check"]["ori_max_rad"] < 1e-6  # the model as if nothing happened
    assert main(["certify", str(run), "--scene", "station_rack", "--out",
                 str(run / "cert.json")]) == 0
    assert main(["simulate", str(run), "--scene", "station_rack", "--deformation",
                 "puma560_drift_geometric", "--cert", str(run / "cert.json"), "--out",
                 str(run / "sim.json")]) == 0
    sim = json.loads((run / "sim.json").read_text())
    cert = json.loads((run / "cert.json").read_text())
    assert sim["summary"]["false_certificates"] == 0
    assert sim["summary"]["certified"] == sim["summary"]["tasks"] == 16
    bounds = {c["task"]: c["figures"] for c in cert["certificates"] if c["model"] == "learned"}
    for r in sim["results"]:
        assert r["lateral_mm"] <= bounds[r["task"]]["bound_pos_mm"]
        assert r["angular_rad"] <= bounds[r["task"]]["bound_ori_rad"]
    capsys.readouterr()


def test_a_turned_reference_stays_inside_the_composed_bound(puma, rng):
    """The nu reading at the theta-grid's wrist is the reference every theta reading's
    Omega0 is taken against: turned just under what its check flags, it turns the whole
    model's Omega (Omega0 everywhere, G near it), and no more than undetected_rotation_error
    allows, on random joints; the bound is not vacuous."""
    from safelearn.certificates import forward_pose
    from safelearn.learners import DecomposedConfig, DecomposedLearner
    from safelearn.learners.fitting import undetected_rotation_error
    from safelearn.sim.arm import SimulatedArm

    cfg = DecomposedConfig(4, 4, "trig", 1, dx="grid", measurement_m=1e-4,
                           measurement_rad=FLOOR)
    learner = DecomposedLearner(puma, cfg)
    arm = SimulatedArm(puma)
    nus = [s for s in learner.samples() if s.role == "nu"]
    wrist = nus[21].q[3:]  # the theta-grid's wrist: a knot of the nu-grid, as a plan's
    samples = nus + [type(s)(s.role, s.knot, np.concatenate([s.q[:3], wrist]))
                     for s in learner.samples() if s.role == "theta"]
    records = [Record(s.role, s.knot, s.q, o.position, o.rotation)
               for s in samples for o in [arm.move(s.q)]]
    clean = learner.fit(records)
    j = 21
    row = int(np.flatnonzero([np.allclose(k, records[j].q[3:]) for k in clean.knots_nu])[0])
    assert np.all(clean.reference_nu == row)  # every theta reading was taken against it
    h = clean.g_learned.leverage(clean.knots_nu)[row]
    q = np.column_stack([rng.uniform(puma.ws_lower[:3], puma.ws_upper[:3], (300, 3)),
                         rng.uniform(learner.nu_nodes[0][0], learner.nu_nodes[0][-1],
                                     (300, 3))])
    vec = rng.normal(size=3)
    vec *= 0.9 * OUTLIER_SIGMAS * FLOOR / np.sqrt(1 - h) / np.linalg.norm(vec)
    bad = list(records)
    r = records[j]
    bad[j] = Record(r.role, r.knot, r.q, r.position,
                    Rotation.from_rotvec(vec).as_matrix() @ r.rotation)
    model = learner.fit(bad)  # not flagged
    moved = geodesic(forward_pose(model, q)[:, :3, :3], forward_pose(clean, q)[:, :3, :3])
    bound = undetected_rotation_error(model.f_learned, model.knots_theta,
                                      model.reading_loo_rad, model.g_learned, model.knots_nu,
                                      model.nu_loo_rad, model.reference_nu,
                                      model.reading_sigma_rad, q)
    assert moved.max() > 0.5 * np.linalg.norm(vec)  # the turn reached the whole model
    assert np.all(moved <= bound)
    assert (moved / bound).max() > 0.3
    # the same reading's G alone would not cover it: the reference's share is needed
    alone = undetected_reading_error(model.g_learned, model.knots_nu, model.nu_loo_rad,
                                     model.reading_sigma_rad, q[:, 3:])
    assert np.any(moved > alone)
    # turned by 2 mrad it is flagged (as a nu reading: G's check sees it; where the theta
    # readings at its wrist are a part of the grid, they disagree too, and it still comes
    # first: the station campaign below)
    bad[j] = Record(r.role, r.knot, r.q, r.position,
                    Rotation.from_rotvec([2e-3, 0.0, 0.0]).as_matrix() @ r.rotation)
    with pytest.raises(OutlierReading) as info:
        learner.fit(bad)
    assert info.value.flagged[0] == j and info.value.role == "nu"
