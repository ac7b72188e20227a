from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def puma():
    from safelearn.robot import load_robot

    return load_robot("puma560")


@pytest.fixture(scope="session")
def station():
    from safelearn.robot import load_robot

    return load_robot("station_arm")


@pytest.fixture(scope="session")
def station_run(tmp_path_factory):
    """A small campaign in the station: 4 knots per axis, degree 1 (exact for this drift),
    the geometric drift (tests/test_mission.py and tests/test_workspace.py)."""
    from safelearn.app import relearn
    from safelearn.deformation import load_deformation
    from safelearn.learners import DecomposedConfig
    from safelearn.planning import RelearnOptions, make_plan
    from safelearn.robot import load_robot
    from safelearn.safety.scene import load_scene

    root = tmp_path_factory.mktemp("mission")
    scene = load_scene("station_rack")
    plan, _ = make_plan(load_robot("puma560"), scene, DecomposedConfig(4, 4, "trig", 1), seed=1)
    plan.save(root / "plan.json")
    relearn(load_robot("puma560"),
            load_deformation(ROOT / "drifts" / "puma560_drift_geometric.yaml"),
            RelearnOptions(basis="trig", degree=1, knots=4), root / "run", scene=scene,
            plan_path=root / "plan.json", n_check=100)
    return root / "run"
