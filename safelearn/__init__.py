"""safelearn: relearn the inverse kinematics of a drifted arm with few, safe movements.

The public API (what a mission-prep script needs; everything else is internal)::

    import safelearn as sl
    robot = sl.load_robot("puma560")                 # a shipped robot, or a YAML path
    scene = sl.load_scene("station_rack")             # a shipped scene, or a YAML path
    drift = sl.load_deformation("puma560_drift_geometric")
    summary = sl.relearn(robot, drift, sl.RelearnOptions(degree=1, knots=4), "run",
                         scene=scene)                 # plan, execute, fit, save run/
    model = sl.load_model("run")                      # model.solve(T) -> IKSolution
    T = model.fk(q); J = model.jacobian(q)            # the learned forward model
    cert = sl.certify("run", scene)                   # task certificates (a scene or its name)
    sim = sl.simulate("run", scene, drift, certification=cert)
    sl.write_report("run", "run/report")
    ops = sl.operate("run", scene, drift, sl.OperateOptions(cycles=10), "ops")
                                                      # work, relearning on-line

Names are imported on first use, so ``import safelearn`` stays light.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

#: public name -> module that defines it
_EXPORTS = {
    "load_robot": "robot", "Robot": "robot",
    "load_scene": "safety.scene", "Scene": "safety.scene",
    "load_deformation": "deformation", "Deformation": "deformation",
    "SimulatedArm": "sim.arm", "Arm": "arm", "Observation": "arm", "Noise": "sim.arm",
    "RelearnOptions": "planning",
    "relearn": "app", "plan": "app", "certify": "app", "simulate": "app", "demo": "app",
    "certify_workspace": "app", "RelearnSummary": "app",
    "check_scene": "scene_check", "Progress": "progress",
    "load_model": "model_io", "save_model": "model_io",
    "IKSolution": "ik", "as_poses": "ik",
    "CertificationResult": "certificates", "Certificate": "certificates",
    "Figures": "certificates",
    "SimulationResult": "tasks",
    "PlanSummary": "safety.traversal", "TraversalPlan": "safety.traversal",
    "write_report": "report.render",
    "operate": "operate", "OperateOptions": "operate", "OperateSummary": "operate",
    "SafelearnError": "errors", "InputError": "errors",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'safelearn' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
