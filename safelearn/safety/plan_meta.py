"""What a plan says of itself beyond its commands: :class:`PlanMeta`, inside its digest.

The learner of a campaign is built from ``config`` and ``theta0``, a resumed run decides
whether to probe from ``belief``, the fit takes the knots in ``probed`` from the probe's
journal: an edit of any of them must be refused like an edit of the commands. Every field
is typed, validated where plan.json is read, and part of the text the plan's digest covers
(:meth:`PlanMeta.digest_text`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from ..errors import InputError

#: the roles a probed knot may have (the campaign's grids)
PROBED_ROLES = ("theta", "nu")
#: the parts of a plan's cost in movements (planning.movement_costs)
COST_KEYS = ("nu", "nu_again", "theta", "theta_again", "validation", "via_points", "home",
             "from_probe")


@dataclass(frozen=True)
class ProbeKnots:
    """The campaign's knots a probe's plan reads: the nu-grid's arm pose ``theta0`` (3,) rad
    and the grids' sizes ``grids`` (theta knots, nu knots)."""

    theta0: tuple[float, float, float]
    grids: tuple[int, int]

    def to_json(self) -> dict[str, Any]:
        return {"theta0": list(self.theta0), "grids": list(self.grids)}


@dataclass(frozen=True)
class PlanMeta:
    """The metadata of a :class:`~safelearn.safety.traversal.TraversalPlan`.

    ``probe``: a probe's plan; ``knots``: the campaign's knots it reads (a probe's plan);
    ``config``: the learner configuration (``DecomposedConfig`` as JSON; checked by
    ``planning.learner_for``); ``theta0`` (3,) rad: the nu-grid's arm pose; ``belief``: the
    campaign was planned for the probe's belief; ``probed``: (role, knot) the probe read and
    the plan does not visit; ``unsafe_theta`` / ``unsafe_nu``: knots no safe place was found
    for; ``read_twice_theta`` / ``read_twice_nu``: knots read a second time; ``unreached_samples``:
    samples no certified motion reaches (left out); ``movements``: what each part costs
    (``COST_KEYS``); ``fit_condition``: the trig fit's condition number per grid;
    ``moved_knots`` and ``sample_plan``: the sample plan's account of moved knots and its
    counts (JSON objects, for the report).
    """

    probe: bool = False
    knots: ProbeKnots | None = None
    fit_condition: dict[str, float] | None = None
    config: dict[str, Any] | None = None
    theta0: tuple[float, float, float] | None = None
    unsafe_theta: tuple[int, ...] = ()
    unsafe_nu: tuple[int, ...] = ()
    read_twice_theta: tuple[int, ...] = ()
    read_twice_nu: tuple[int, ...] = ()
    probed: tuple[tuple[str, int], ...] = ()
    moved_knots: dict[str, Any] | None = None
    sample_plan: dict[str, Any] | None = None
    unreached_samples: tuple[int, ...] = ()
    movements: dict[str, int] | None = field(default=None)
    belief: bool = False

    def to_json(self) -> dict[str, Any]:
        """Every field, in order (tuples as lists, None as null)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, ProbeKnots):
                v = v.to_json()
            elif isinstance(v, tuple):
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            out[f.name] = v
        return out

    def digest_text(self) -> str:
        """The canonical JSON the plan's digest covers (sorted keys, no spaces)."""
        return json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"),
                          allow_nan=True)

    @classmethod
    def from_json(cls, data: object, path: str | Path | None = None) -> PlanMeta:
        """Validate plan.json's ``meta`` (a missing key takes its default, an unknown one is
        refused: ``InputError`` naming ``meta.KEY``)."""
        if data is None:
            return cls()
        if not isinstance(data, dict):
            raise InputError(path, "meta", "must be an object")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(path, f"meta.{unknown[0]}", "is not a field of a plan's meta")
        r = _Reader(data, path)
        return cls(
            probe=r.flag("probe"), knots=r.knots("knots"),
            fit_condition=r.numbers("fit_condition"), config=r.mapping("config"),
            theta0=r.triple("theta0"), unsafe_theta=r.indices("unsafe_theta"),
            unsafe_nu=r.indices("unsafe_nu"), read_twice_theta=r.indices("read_twice_theta"),
            read_twice_nu=r.indices("read_twice_nu"),
            probed=r.probed("probed"), moved_knots=r.mapping("moved_knots"),
            sample_plan=r.mapping("sample_plan"),
            unreached_samples=r.indices("unreached_samples"), movements=r.costs("movements"),
            belief=r.flag("belief"))


def _whole(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _real(x: object) -> bool:
    return (isinstance(x, (int, float)) and not isinstance(x, bool)
            and not (isinstance(x, float) and math.isnan(x)))


class _Reader:
    """Typed reads of the fields of plan.json's ``meta``; errors name ``meta.KEY``."""

    def __init__(self, data: dict[str, Any], path: object) -> None:
        self.data, self.path = data, path

    def _bad(self, key: str, what: str) -> InputError:
        return InputError(None if self.path is None else str(self.path), f"meta.{key}", what)

    def flag(self, key: str) -> bool:
        v = self.data.get(key, False)
        if not isinstance(v, bool):
            raise self._bad(key, "must be true or false")
        return v

    def indices(self, key: str) -> tuple[int, ...]:
        v = self.data.get(key, [])
        if not isinstance(v, list) or not all(_whole(x) and x >= 0 for x in v):
            raise self._bad(key, "must list whole numbers >= 0")
        return tuple(v)

    def triple(self, key: str) -> tuple[float, float, float] | None:
        v = self.data.get(key)
        if v is None:
            return None
        if not isinstance(v, list) or len(v) != 3 or not all(
                _real(x) and math.isfinite(x) for x in v):
            raise self._bad(key, "must be 3 finite numbers (rad)")
        return (v[0], v[1], v[2])

    def mapping(self, key: str) -> dict[str, Any] | None:
        v = self.data.get(key)
        if v is not None and not isinstance(v, dict):
            raise self._bad(key, "must be an object or null")
        return v

    def numbers(self, key: str) -> dict[str, float] | None:
        v = self.mapping(key)
        if v is not None and not all(_real(x) for x in v.values()):
            raise self._bad(key, "must map names to numbers")
        return v

    def costs(self, key: str) -> dict[str, int] | None:
        v = self.mapping(key)
        if v is not None and (set(v) - set(COST_KEYS) or not all(
                _whole(x) and x >= 0 for x in v.values())):
            raise self._bad(key, f"must map some of {list(COST_KEYS)} to whole numbers >= 0")
        return v

    def probed(self, key: str) -> tuple[tuple[str, int], ...]:
        v = self.data.get(key, [])
        ok = isinstance(v, list) and all(
            isinstance(x, list) and len(x) == 2 and x[0] in PROBED_ROLES and _whole(x[1])
            and x[1] >= 0 for x in v)
        if not ok:
            raise self._bad(key, "must list [role, knot] pairs (role theta or nu, knot a "
                            "whole number >= 0): plan the campaign again")
        return tuple((str(r), int(k)) for r, k in v)

    def knots(self, key: str) -> ProbeKnots | None:
        v = self.mapping(key)
        if v is None:
            return None
        theta0, grids = v.get("theta0"), v.get("grids")
        if set(v) != {"theta0", "grids"} or not isinstance(theta0, list) or len(theta0) != 3 \
                or not all(_real(x) and math.isfinite(x) for x in theta0) \
                or not isinstance(grids, list) or len(grids) != 2 \
                or not all(_whole(x) and x > 0 for x in grids):
            raise self._bad(key, "must name the campaign's theta0 (3 numbers, rad) and grids "
                            "(2 knot counts)")
        return ProbeKnots((theta0[0], theta0[1], theta0[2]), (grids[0], grids[1]))
