"""The figures of a plan: :class:`PlanSummary`, the ``summary`` of PLAN.json (m, rad, s)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from ..fileio import Fields, JsonResult


@dataclass(frozen=True)
class PlanSummary(JsonResult):
    """The figures of a plan (the ``summary`` of PLAN.json; m, rad, s).

    Traversal: ``detours`` (OMPL detours), ``via_points`` (commands that observe
    nothing, home excluded), ``min_clearance_m`` / ``min_surplus_m`` over every
    certified motion, the global ``margin_m`` and ``risk_margins_m`` per zone, the
    ``joint_travel_rad`` of the plan against the plain serpentine, ``commands``,
    ``planning_s``, ``max_step_rad`` between two checks. Grid plans (made by
    ``safelearn plan``) add ``knots_per_axis``, ``fit_condition`` (trig: per grid,
    None for a PSOM), ``knots_total``, ``knots_unsafe`` and ``wrist_changes``.
    """

    detours: int
    via_points: int
    min_clearance_m: float
    min_surplus_m: float
    margin_m: float
    risk_margins_m: dict
    joint_travel_rad: float
    joint_travel_serpentine_rad: float
    commands: int
    planning_s: float
    max_step_rad: float
    knots_per_axis: int | None = None
    fit_condition: dict | None = None
    knots_total: int | None = None
    knots_unsafe: int | None = None
    wrist_changes: int | None = None

    GRID_KEYS: ClassVar[tuple[str, ...]] = ("knots_per_axis", "fit_condition", "knots_total",
                                            "knots_unsafe", "wrist_changes")

    def to_json(self) -> dict:
        out = super().to_json()
        if self.knots_per_axis is None:  # a traversal of given samples, not a grid plan
            out = {k: v for k, v in out.items() if k not in self.GRID_KEYS}
        return out

    def text(self) -> str:
        """One line for the CLI."""
        knots = ("" if self.knots_total is None else
                 f"{self.knots_total} knots, {self.knots_unsafe} unsafe, {self.wrist_changes} "
                 "wrist changes, ")
        return (f"{knots}{self.detours} detours, {self.commands} commands, min clearance "
                f"{self.min_clearance_m * 1e3:.1f} mm, joint travel {self.joint_travel_rad:.1f} "
                f"rad (serpentine {self.joint_travel_serpentine_rad:.1f}), planned in "
                f"{self.planning_s:.1f} s")

    @classmethod
    def from_json(cls, f: Fields) -> PlanSummary:
        """Validated from the ``summary`` object of a plan file."""
        def num(key: str, low: float | None = None) -> float:
            return f.number(key, low=low)

        risk = _section(f, "risk_margins_m")
        grid: dict[str, Any] = {}  # the keys of a grid plan, as PlanSummary names them
        if f.has("knots_per_axis"):
            fc = f.data.get("fit_condition")
            if fc is not None:
                fc_f = _section(f, "fit_condition")
                fc = {k: fc_f.number(k, low=0) for k in fc_f.data}
            grid = {"knots_per_axis": int(num("knots_per_axis", 2)), "fit_condition": fc,
                    "knots_total": int(num("knots_total", 0)),
                    "knots_unsafe": int(num("knots_unsafe", 0)),
                    "wrist_changes": int(num("wrist_changes", 0))}
        return cls(detours=int(num("detours", 0)), via_points=int(num("via_points", 0)),
                   min_clearance_m=num("min_clearance_m"), min_surplus_m=num("min_surplus_m"),
                   margin_m=num("margin_m", 0),
                   risk_margins_m={k: risk.number(k, low=0) for k in risk.data},
                   joint_travel_rad=num("joint_travel_rad", 0),
                   joint_travel_serpentine_rad=num("joint_travel_serpentine_rad", 0),
                   commands=int(num("commands", 2)), planning_s=num("planning_s", 0),
                   max_step_rad=num("max_step_rad", 0), **grid)


def _section(f: Fields, key: str) -> Fields:
    """The required mapping ``key`` of ``f`` (missing: the InputError of Fields.sub)."""
    sub = f.sub(key)
    assert sub is not None  # required: Fields.sub raises when it is missing
    return sub
