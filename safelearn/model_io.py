"""Saving and loading learned IK models as ``model.json`` + ``model.npz`` (never pickle).

model.json holds the method, the robot's name and digest, the configuration,
scalars and the SHA-256 of model.npz; model.npz the arrays (read with
``allow_pickle=False``). Loading checks every field and refuses a model made for
another robot, or whose arrays were altered.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any, cast

import numpy as np

from .errors import InputError, SafelearnError
from .fileio import Fields, NpzArrays, load_json_object, write_atomic
from .learners import DecomposedConfig, DecomposedIK
from .learners.standard import StandardIK
from .psom import LocalPSOM
from .representation import function_from_file, function_to_file
from .robot import Robot, load_robot
from .rundir import MODEL_JSON, MODEL_NPZ

FORMAT = "safelearn-model"
VERSION = 1


def save_model(model: DecomposedIK | StandardIK, run_dir: str | Path) -> tuple[Path, Path]:
    """Write RUN_DIR/model.json and RUN_DIR/model.npz."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"format": FORMAT, "version": VERSION,
                            "robot": {"name": model.robot.name, "digest": model.robot.digest(),
                                      "tool_m": [float(x) for x in model.robot.tool]}}
    if model.robot.source is not None:  # the file it was read from (a robot of one's own)
        meta["robot"]["file"] = str(Path(model.robot.source).resolve())
    arrays: dict[str, np.ndarray] = {}
    meta["method"] = model.method
    if isinstance(model, DecomposedIK):  # method "decomposed"
        _decomposed_parts(model, meta, arrays)
    else:
        meta["orientation"] = model.orientation
        meta["tolerance_mm"] = model.tolerance_mm
        m, a = function_to_file("p", model.psom)
        meta["p"] = m
        arrays.update(a)
    json_path, npz_path = run_dir / MODEL_JSON, run_dir / MODEL_NPZ
    buf = io.BytesIO()
    # Any: np.savez's keywords are the arrays' names (its allow_pickle is not among them)
    named: dict[str, Any] = {k: np.asarray(v, dtype=float) for k, v in arrays.items()}
    np.savez(buf, **named)
    meta["npz_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    write_atomic(npz_path, buf.getvalue())
    write_atomic(json_path, json.dumps(meta, indent=2) + "\n")
    return json_path, npz_path


def _decomposed_parts(model: DecomposedIK, meta: dict[str, Any],
                      arrays: dict[str, np.ndarray]) -> None:
    """A decomposed model's entries of model.json (into ``meta``) and its arrays (into
    ``arrays``, by their names in model.npz)."""
    meta["config"] = asdict(model.config)
    meta["tolerances"] = list(model.tolerances)
    meta["reading_sigma_m"] = model.reading_sigma_m
    meta["offset_reading_m"] = model.offset_reading_m
    if model.offset_ss_m2 is not None:  # the noise the Delta-X readings show
        assert model.offset_dof is not None  # the Delta-X fit sets the two together
        meta["offset_noise"] = {"ss_m2": [float(x) for x in model.offset_ss_m2],
                                "dof": int(model.offset_dof)}
    if model.reading_loo_m is not None:
        arrays["reading_loo_m"] = model.reading_loo_m
    if model.reading_sigma_rad is not None:  # the orientations checked too
        # the orientation check sets these together (the fit, load_model)
        assert model.reading_loo_rad is not None and model.nu_loo_rad is not None
        assert model.reference_nu is not None
        meta["reading_sigma_rad"] = model.reading_sigma_rad
        arrays["reading_loo_rad"] = model.reading_loo_rad
        arrays["nu_loo_rad"] = model.nu_loo_rad
        arrays["reference_nu"] = model.reference_nu
    for name in ("f", "g"):
        m, a = function_to_file(name, getattr(model, f"{name}_learned"))
        meta[name] = m
        arrays.update(a)
    arrays.update(theta0=model.theta0, nu_prime=model.nu_prime, v=model.v,
                  knots_theta=model.knots_theta, knots_nu=model.knots_nu,
                  missing_theta=model.missing_theta, missing_nu=model.missing_nu)
    meta["missing_knots"] = {"theta": [int(x) for x in model.missing_theta],
                             "nu": [int(x) for x in model.missing_nu],
                             "treatment": "left out of the fit" if model.config.basis
                             == "trig" else "filled by extrapolation"}


def _optional(f: Fields, key: str) -> float | None:
    """A number >= 0, or None where it is absent or null (not checked)."""
    return f.number(key, low=0) if f.has(key) else None


def _section(f: Fields, key: str) -> Fields:
    """The required mapping ``key`` of ``f`` (missing: the InputError of Fields.sub)."""
    sub = f.sub(key)
    assert sub is not None  # required: Fields.sub raises when it is missing
    return sub


def load_model(run_dir: str | Path, robot: Robot | None = None) -> DecomposedIK | StandardIK:
    """Read RUN_DIR/model.json + model.npz; ``robot`` defaults to the shipped one by name.

    Refuses a model whose robot digest differs from the robot's.
    """
    run_dir = Path(run_dir)
    json_path = run_dir / MODEL_JSON
    meta = load_json_object(json_path)
    f = Fields(meta, json_path)
    if f.string("format") != FORMAT:
        raise f.error("format", f"expected {FORMAT!r}")
    if int(f.number("version")) != VERSION:
        raise f.error("version", f"expected {VERSION}")
    robot = _model_robot(f, json_path, robot)
    npz = run_dir / MODEL_NPZ
    if npz.exists() and f.has("npz_sha256") and \
            hashlib.sha256(npz.read_bytes()).hexdigest() != f.string("npz_sha256"):
        raise InputError(npz, None, "does not match the digest in model.json (altered, damaged "
                         "or from another run)")
    if not f.has("npz_sha256"):
        raise f.error("npz_sha256", "missing (the digest of model.npz)")
    arrays = NpzArrays(npz)
    method = f.string("method")
    if method == "decomposed":
        return _load_decomposed(f, arrays, robot, json_path, npz)
    if method == "standard":
        tol = meta.get("tolerance_mm")
        # the standard IK's function is a Local PSOM (the kind its file names)
        psom = cast(LocalPSOM, function_from_file(_section(f, "p"), arrays, "p", 6))
        return StandardIK(robot=robot, psom=psom,
                          orientation=f.string("orientation"),
                          tolerance_mm=None if tol is None else f.number("tolerance_mm", low=0))
    raise f.error("method", f"unknown method {method!r}; expected 'decomposed' or 'standard'")


def _model_robot(f: Fields, json_path: Path, robot: Robot | None) -> Robot:
    """The robot of model.json's ``robot``, with the model's tool point (m): ``robot``
    when given, else the file the model recorded (``file``, a robot of one's own) where it
    still holds that robot, else the shipped one by name; refused when its name or digest
    differ."""
    rf = _section(f, "robot")
    name, digest = rf.string("name"), rf.string("digest")
    tool = rf.vector("tool_m", 3, low=-2, high=2) if rf.has("tool_m") else None

    def as_used(r: Robot) -> Robot:  # the mission's tool (the scene's) is part of the model
        return r if tool is None else r.replace(tool=tool)

    if robot is None:
        file = rf.data.get("file")
        if isinstance(file, str) and Path(file).is_file():
            try:
                own = as_used(load_robot(file))
            except InputError:  # edited into something else since: the shipped one by name
                own = None
            if own is not None and own.name == name and own.digest() == digest:
                return own
        robot = load_robot(name)
    robot = as_used(robot)
    if robot.name != name or robot.digest() != digest:
        raise InputError(json_path, "robot", f"model was made for robot {name!r} "
                         f"(digest {digest[:12]}), not for {robot.name!r} "
                         f"(digest {robot.digest()[:12]})")
    return robot


def _load_decomposed(f: Fields, arrays: NpzArrays, robot: Robot, json_path: Path,
                     npz: Path) -> DecomposedIK:
    """A decomposed model from model.json's fields ``f`` and model.npz's ``arrays``."""
    cf = _section(f, "config")
    try:
        config = DecomposedConfig(**cf.data)
    except (TypeError, SafelearnError) as exc:
        raise f.error("config", str(exc)) from None
    tol = f.vector("tolerances", 2, low=0)
    missing_theta = arrays.get("missing_theta", (None,)).astype(int)
    missing_nu = arrays.get("missing_nu", (None,)).astype(int)
    knots_theta = arrays.get("knots_theta", (None, 3))
    loo = (arrays.get("reading_loo_m", (len(knots_theta),))
           if "reading_loo_m" in arrays.data else None)
    if loo is not None and np.any(loo < 0):
        raise InputError(npz, "reading_loo_m", "must be finite and >= 0")
    checked = [loo is not None, _optional(f, "reading_sigma_m") is not None,
               _optional(f, "offset_reading_m") is not None]
    if any(checked) and not all(checked):
        raise InputError(json_path, "reading_sigma_m", "the check of the readings needs "
                         "reading_sigma_m, offset_reading_m and reading_loo_m together")
    knots_nu = arrays.get("knots_nu", (None, 3))
    loo_rad, nu_loo, reference = _orientation_check(f, arrays, json_path, npz, all(checked),
                                                    len(knots_theta), len(knots_nu))
    offset_ss, offset_dof = _offset_noise(f)
    return DecomposedIK(robot=robot, config=config, theta0=arrays.get("theta0", (3,)),
                        nu_prime=arrays.get("nu_prime", (3,)), v=arrays.get("v", (3,)),
                        f_learned=function_from_file(_section(f, "f"), arrays, "f", 3),
                        g_learned=function_from_file(_section(f, "g"), arrays, "g", 3),
                        knots_theta=knots_theta, reading_loo_m=loo,
                        knots_nu=knots_nu, reading_loo_rad=loo_rad, nu_loo_rad=nu_loo,
                        reference_nu=reference,
                        reading_sigma_rad=_optional(f, "reading_sigma_rad"),
                        tolerances=(float(tol[0]), float(tol[1])),
                        missing_theta=missing_theta, missing_nu=missing_nu,
                        reading_sigma_m=_optional(f, "reading_sigma_m"),
                        offset_reading_m=_optional(f, "offset_reading_m"),
                        offset_ss_m2=offset_ss, offset_dof=offset_dof)


def _orientation_check(f: Fields, arrays: NpzArrays, json_path: Path, npz: Path,
                       positions: bool, n_theta: int, n_nu: int,
                       ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """The check of the orientations, all or nothing and only with the check of the
    ``positions``: (reading_loo_rad (n_theta,) rad, nu_loo_rad (n_nu,) rad, reference_nu
    (n_theta,) int rows of knots_nu or -1), or three None where the model has none."""
    ori = [_optional(f, "reading_sigma_rad") is not None] + [
        k in arrays.data for k in ("reading_loo_rad", "nu_loo_rad", "reference_nu")]
    if any(ori) and not (all(ori) and positions):
        raise InputError(json_path, "reading_sigma_rad", "the check of the orientations "
                         "needs reading_sigma_rad, reading_loo_rad, nu_loo_rad and "
                         "reference_nu together, "
                         "with the check of the positions")
    if not all(ori):
        return None, None, None
    loo_rad = arrays.get("reading_loo_rad", (n_theta,))
    nu_loo = arrays.get("nu_loo_rad", (n_nu,))
    if np.any(loo_rad < 0) or np.any(nu_loo < 0):
        raise InputError(npz, "reading_loo_rad", "must be finite and >= 0")
    reference = arrays.get("reference_nu", (n_theta,))
    if np.any(reference != np.round(reference)) or np.any(reference < -1) or \
            np.any(reference >= n_nu):
        raise InputError(npz, "reference_nu", "must hold rows of knots_nu or -1")
    return loo_rad, nu_loo, reference.astype(int)


def _offset_noise(f: Fields) -> tuple[np.ndarray | None, int | None]:
    """model.json's ``offset_noise``: the per-axis sum of the squared residuals (3,) m^2
    of the Delta-X fit and its degrees of freedom; (None, None) in models made before it
    was kept."""
    if not f.has("offset_noise"):  # absent in models made before it was kept
        return None, None
    on = _section(f, "offset_noise")
    offset_ss = on.vector("ss_m2", 3, low=0)
    dof = on.number("dof", low=0)
    if dof != int(dof):
        raise on.error("dof", "must be a whole number")
    return offset_ss, int(dof)
