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
