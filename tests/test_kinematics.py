"""FK against an independent DH product, pinocchio, URDF consistency, the wrist check."""

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import ROOT
from scipy.spatial.transform import Rotation

from safelearn.cli import main
from safelearn.csvio import read_poses, write_joints
from safelearn.errors import NotSphericalWrist
from safelearn.pinocchio_model import PinocchioModel
from safelearn.robot import load_robot
from safelearn.urdf import robot_to_urdf


def dh_matrix(theta, d, a, alpha):
    """A = Rz(theta) Tz(d) Tx(a) Rx(alpha), written out independently of the package."""
    rz = np.array([[np.cos(theta), -np.sin(theta), 0, 0], [np.sin(theta), np.cos(theta), 0, 0],
                   [0, 0, 1, 0], [0, 0, 0, 1]])
    tz = np.eye(4)
    tz[2, 3] = d
    tx = np.eye(4)
    tx[0, 3] = a
    rx = np.array([[1, 0, 0, 0], [0, np.cos(alpha), -np.sin(alpha), 0],
                   [0, np.sin(alpha), np.cos(alpha), 0], [0, 0, 0, 1]])
    return rz @ tz @ tx @ rx


def reference_fk(robot_file: Path, q: np.ndarray, deformation_file: Path | None = None):
    """Tool pose from the YAML numbers alone (and the deformation YAML), one pose at a time."""
    spec = yaml.safe_load(robot_file.read_text())
    dh = spec["dh"]
    a = np.array(dh["a_mm"], float) / 1e3
    d = np.array(dh["d_mm"], float) / 1e3
    alpha = np.radians(dh["alpha_deg"])
    off = np.radians(dh.get("theta_offset_deg", [0] * 6))
    tool = np.array(spec.get("tool_mm", [0, 0, 0]), float) / 1e3
    qmap = lambda qq: qq  # noqa: E731
    if deformation_file is not None:
        dfm = yaml.safe_load(deformation_file.read_text())
        delta = dfm.get("dh_delta", {})
        a = a + np.array(delta.get("a_mm", [0] * 6)) / 1e3
        d = d + np.array(delta.get("d_mm", [0] * 6)) / 1e3
        alpha = alpha + np.radians(delta.get("alpha_deg", [0] * 6))
        off = off + np.radians(delta.get("theta_deg", [0] * 6))
        if "tool_mm" in dfm:
            tool = np.array(dfm["tool_mm"], float) / 1e3
        joff = np.radians(dfm.get("joint_offsets_deg", [0] * 6))
        tr = dfm.get("transmission", {})
        amp = np.radians(tr.get("amplitude_deg", [0] * 6))
        ph = np.radians(tr.get("phase_deg", [0] * 6))
        qmap = lambda qq: qq + joff + amp * np.sin(qq + ph)  # noqa: E731
    out = []
    for qk in q:
        qr = qmap(qk)
        T = np.eye(4)
        for i in range(6):
            T = T @ dh_matrix(qr[i] + off[i], d[i], a[i], alpha[i])
        P = np.eye(4)
        P[:3, 3] = tool
        out.append(T @ P)
    return np.array(out)


def geodesic(Ra, Rb):
    return np.linalg.norm(Rotation.from_matrix(np.swapaxes(Ra, 1, 2) @ Rb).as_rotvec(), axis=1)


CASES = [("puma560", None), ("puma560", "puma560_drift_geometric.yaml"),
         ("puma560", "puma560_drift_transmission.yaml"), ("station_arm", None)]


@pytest.mark.parametrize("robot_name,deformation", CASES)
def test_cli_fk_matches_independent_dh(tmp_path, robot_name, deformation):
    robot = load_robot(robot_name)
    q = np.random.default_rng(7).uniform(robot.lower, robot.upper, (1000, 6))
    write_joints(tmp_path / "q.csv", q)
    argv = ["fk", "--robot", robot_name, "--joints", str(tmp_path / "q.csv"),
            "--out", str(tmp_path / "p.csv")]
    dfile = None if deformation is None else ROOT / "drifts" / deformation
    if dfile is not None:
        argv += ["--deformation", str(dfile)]
    assert main(argv) == 0
    got = read_poses(tmp_path / "p.csv")
    want = reference_fk(ROOT / "robots" / f"{robot_name}.yaml", q, dfile)
    assert np.abs(got[:, :3, 3] - want[:, :3, 3]).max() < 1e-9
    assert geodesic(got[:, :3, :3], want[:, :3, :3]).max() < 1e-9


@pytest.mark.parametrize("name", ["puma560", "station_arm"])
def test_numpy_and_pinocchio_fk_agree(name):
    robot = load_robot(name)
    q = np.random.default_rng(3).uniform(robot.lower, robot.upper, (300, 6))
    assert np.abs(robot.fk(q) - PinocchioModel(robot).fk(q)).max() < 1e-9


@pytest.mark.parametrize("name", ["puma560", "station_arm"])
def test_committed_urdf_matches_yaml(name):
    robot = load_robot(name)
    assert robot.urdf_path.read_text() == robot_to_urdf(robot), (
        f"robots/{name}.urdf is stale: run `safelearn urdf --all`")


def test_pinocchio_loads_collision_geometry(puma):
    # 7 shapes; capsules become a cylinder and two spheres -> 7 + 2*2 = 11... count them
    n_caps = sum(s.kind == "capsule" for s in puma.shapes)
    assert PinocchioModel(puma).collision_model.ngeoms == len(puma.shapes) + 2 * n_caps


def test_pinocchio_jacobian_matches_finite_differences(puma, rng):
    q = rng.uniform(puma.ws_lower, puma.ws_upper, (5, 6))
    J = PinocchioModel(puma).jacobian(q)
    eps = 1e-6
    for k in range(5):
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = eps
            Tp, Tm = puma.fk(q[k] + dq)[0], puma.fk(q[k] - dq)[0]
            dp = (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
            dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * eps) @ puma.fk(q[k])[0, :3, :3].T
            w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
            assert np.allclose(J[k, :3, j], dp, atol=1e-7)
            assert np.allclose(J[k, 3:, j], w, atol=1e-7)


def test_wrist_center_depends_on_first_three_joints_only(puma, rng):
    q = rng.uniform(puma.lower, puma.upper, (50, 6))
    q2 = q.copy()
    q2[:, 3:] = rng.uniform(puma.lower[3:], puma.upper[3:], (50, 3))
    assert np.abs(puma.wrist_center(q) - puma.wrist_center(q2)).max() < 1e-12


@pytest.mark.parametrize("field,index", [("a_mm", 3), ("a_mm", 4), ("d_mm", 4)])
def test_arm_without_crossing_axes_is_refused(tmp_path, field, index):
    spec = yaml.safe_load((ROOT / "robots" / "puma560.yaml").read_text())
    spec["dh"][field][index] = 12.5
    path = tmp_path / "bent.yaml"
    path.write_text(yaml.safe_dump(spec))
    robot = load_robot(path)
    with pytest.raises(NotSphericalWrist, match=f"{field[0]}{index + 1} = 12.5 mm"):
        robot.check_spherical_wrist()
    write_joints(tmp_path / "q.csv", np.zeros((1, 6)))
    assert main(["fk", "--robot", str(path), "--joints", str(tmp_path / "q.csv"),
                 "--out", str(tmp_path / "p.csv")]) == 2


def test_parallel_wrist_axes_are_refused(tmp_path):
    spec = yaml.safe_load((ROOT / "robots" / "puma560.yaml").read_text())
    spec["dh"]["alpha_deg"][3] = 0.0
    path = tmp_path / "flat.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(NotSphericalWrist, match="parallel"):
        load_robot(path).check_spherical_wrist()
