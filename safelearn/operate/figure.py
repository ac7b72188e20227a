"""OPS_DIR/operate.png: the model's error on the true arm and the detector's statistic
against the movements of a ``safelearn operate`` run."""

from __future__ import annotations

import numpy as np

from ..report.figures import png
from .summary import OperateSummary


def operate_figure(summary: OperateSummary, series: np.ndarray, threshold: float) -> bytes:
    """``safelearn operate``'s picture: the model's error on the true arm (mean and max over
    the workspace poses, mean at the tasks, mm) and, against movements, the size of each
    work reading's innovation with the gate and their CUSUM with its threshold, the
    detections and the targeted campaigns. ``series`` (n, 4): movement, statistic,
    innovation, kind."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    pts = summary.error_over_time
    mv = [p["movement"] for p in pts]
    ax.plot(mv, np.maximum([p["error_mm"] for p in pts], 1e-9), "o-", ms=3, lw=1,
            label="mean over the workspace poses")
    ax.plot(mv, np.maximum([p["error_max_mm"] for p in pts], 1e-9), "-", lw=1,
            color="tab:orange", label="max over the workspace poses")
    ax.plot(mv, np.maximum([p["task_error_mm"] for p in pts], 1e-9), "s-", ms=3, lw=1,
            color="tab:green", label="mean at the tasks")
    ax.set_yscale("log")
    ax.set_ylabel("model's position error\non the true arm (mm)")
    ax.grid(True, which="both", alpha=0.3)
    work = series[:, 3] <= 1
    bx.plot(series[work, 0], series[work, 2], lw=0.5, color="0.65",
            label="size of each innovation")
    bx.plot(series[work, 0], series[work, 1], lw=0.8, label="CUSUM of the innovations")
    bx.axhline(threshold, color="tab:red", ls="--", lw=1, label=f"threshold {threshold:.1f}")
    bx.axhline(summary.gate, color="0.3", ls=":", lw=1, label=f"gate {summary.gate:.1f}")
    bx.set_yscale("symlog", linthresh=1.0)
    top = np.nanmax(series[work, 1:3], initial=threshold) if work.any() else threshold
    bx.set_ylim(0.0, 1.5 * max(top, threshold))
    for c in summary.targeted_campaigns:
        for a in (ax, bx):
            a.axvspan(c["movement"], c["movement"] + c["movements"], color="tab:purple",
                      alpha=0.25, lw=0)
    for d in summary.detections:
        for a in (ax, bx):
            a.axvline(d.movement, color="k", lw=0.8, ls=":")
    bx.set_xlabel("movements (dotted: detections; shaded: targeted campaigns)")
    bx.set_ylabel("statistic (sigmas)")
    bx.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    bx.legend(fontsize=7)
    fig.tight_layout()
    return png(fig)
