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
from typing import Any

import numpy as np

from .errors import InputError, SafelearnError
from .fileio import Fields, NpzArrays, load_json_object, write_atomic
from .learners import DecomposedConfig, DecomposedIK
from .learners.standard import StandardIK
from .representation import function_from_file, function_to_file
from .robot import Robot, load_robot

FORMAT = "safelearn-model"
VERSION = 1


def save_model(model: DecomposedIK | StandardIK, run_dir: str | Path) -> tuple[Path, Path]:
    """Write RUN_DIR/model.json and RUN_DIR/model.npz."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"format": FORMAT, "version": VERSION,
                            "robot": {"name": model.robot.name, "digest": model.robot.digest(),
                                      "tool_m": [float(x) for x in model.robot.tool]}}
    arrays: dict[str, np.ndarray] = {}
    meta["method"] = model.method
    if model.method == "decomposed":
        meta["config"] = asdict(model.config)
        meta["tolerances"] = list(model.tolerances)
        meta["reading_sigma_m"] = model.reading_sigma_m
        meta["offset_reading_m"] = model.offset_reading_m
        if model.offset_ss_m2 is not None:  # the noise the Delta-X readings show
            meta["offset_noise"] = {"ss_m2": [float(x) for x in model.offset_ss_m2],
                                    "dof": int(model.offset_dof)}
        if model.reading_loo_m is not None:
            arrays["reading_loo_m"] = model.reading_loo_m
        if model.reading_sigma_rad is not None:  # the orientations checked too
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
    else:
        meta["orientation"] = model.orientation
        meta["tolerance_mm"] = model.tolerance_mm
        m, a = function_to_file("p", model.psom)
        meta["p"] = m
        arrays.update(a)
    json_path, npz_path = run_dir / "model.json", run_dir / "model.npz"
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v, dtype=float) for k, v in arrays.items()})
    meta["npz_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    write_atomic(npz_path, buf.getvalue())
    write_atomic(json_path, json.dumps(meta, indent=2) + "\n")
    return json_path, npz_path


def _optional(f: Fields, key: str) -> float | None:
    """A number >= 0, or None where it is absent or null (not checked)."""
    return f.number(key, low=0) if f.has(key) else None


def load_model(run_dir: str | Path, robot: Robot | None = None) -> DecomposedIK | StandardIK:
    """Read RUN_DIR/model.json + model.npz; ``robot`` defaults to the shipped one by name.

    Refuses a model whose robot digest differs from the robot's.
    """
    run_dir = Path(run_dir)
    json_path = run_dir / "model.json"
    meta = load_json_object(json_path)
    f = Fields(meta, json_path)
    if f.string("format") != FORMAT:
        raise f.error("format", f"expected {FORMAT!r}")
    if int(f.number("version")) != VERSION:
        raise f.error("version", f"expected {VERSION}")
    rf = f.sub("robot")
    name, digest = rf.string("name"), rf.string("digest")
    robot = load_robot(name) if robot is None else robot
    if rf.has("tool_m"):  # the mission's tool (the scene's tool point) is part of the model
        robot = robot.replace(tool=rf.vector("tool_m", 3, low=-2, high=2))
    if robot.name != name or robot.digest() != digest:
        raise InputError(json_path, "robot", f"model was made for robot {name!r} "
                         f"(digest {digest[:12]}), not for {robot.name!r} "
                         f"(digest {robot.digest()[:12]})")
    npz = run_dir / "model.npz"
    if npz.exists() and f.has("npz_sha256") and \
            hashlib.sha256(npz.read_bytes()).hexdigest() != f.string("npz_sha256"):
        raise InputError(npz, None, "does not match the digest in model.json (altered, damaged "
                         "or from another run)")
    if not f.has("npz_sha256"):
        raise f.error("npz_sha256", "missing (the digest of model.npz)")
    arrays = NpzArrays(npz)
    method = f.string("method")
    if method == "decomposed":
        cf = f.sub("config")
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
        ori = [_optional(f, "reading_sigma_rad") is not None] + [
            k in arrays.data for k in ("reading_loo_rad", "nu_loo_rad", "reference_nu")]
        if any(ori) and not (all(ori) and all(checked)):
            raise InputError(json_path, "reading_sigma_rad", "the check of the orientations "
                             "needs reading_sigma_rad, reading_loo_rad, nu_loo_rad and "
                             "reference_nu together, "
                             "with the check of the positions")
        loo_rad = nu_loo = reference = None
        if all(ori):
            loo_rad = arrays.get("reading_loo_rad", (len(knots_theta),))
            nu_loo = arrays.get("nu_loo_rad", (len(knots_nu),))
            if np.any(loo_rad < 0) or np.any(nu_loo < 0):
                raise InputError(npz, "reading_loo_rad", "must be finite and >= 0")
            reference = arrays.get("reference_nu", (len(knots_theta),))
            if np.any(reference != np.round(reference)) or np.any(reference < -1) or \
                    np.any(reference >= len(knots_nu)):
                raise InputError(npz, "reference_nu", "must hold rows of knots_nu or -1")
            reference = reference.astype(int)
        offset_ss = offset_dof = None
        if f.has("offset_noise"):  # absent in models made before it was kept
            on = f.sub("offset_noise")
            offset_ss = on.vector("ss_m2", 3, low=0)
            offset_dof = on.number("dof", low=0)
            if offset_dof != int(offset_dof):
                raise on.error("dof", "must be a whole number")
            offset_dof = int(offset_dof)
        return DecomposedIK(robot=robot, config=config, theta0=arrays.get("theta0", (3,)),
                            nu_prime=arrays.get("nu_prime", (3,)), v=arrays.get("v", (3,)),
                            f_learned=function_from_file(f.sub("f"), arrays, "f", 3),
                            g_learned=function_from_file(f.sub("g"), arrays, "g", 3),
                            knots_theta=knots_theta, reading_loo_m=loo,
                            knots_nu=knots_nu, reading_loo_rad=loo_rad, nu_loo_rad=nu_loo,
                            reference_nu=reference,
                            reading_sigma_rad=_optional(f, "reading_sigma_rad"),
                            tolerances=(float(tol[0]), float(tol[1])),
                            missing_theta=missing_theta, missing_nu=missing_nu,
                            reading_sigma_m=_optional(f, "reading_sigma_m"),
                            offset_reading_m=_optional(f, "offset_reading_m"),
                            offset_ss_m2=offset_ss, offset_dof=offset_dof)
    if method == "standard":
        tol = meta.get("tolerance_mm")
        return StandardIK(robot=robot, psom=function_from_file(f.sub("p"), arrays, "p", 6),
                          orientation=f.string("orientation"),
                          tolerance_mm=None if tol is None else f.number("tolerance_mm", low=0))
    raise f.error("method", f"unknown method {method!r}; expected 'decomposed' or 'standard'")
