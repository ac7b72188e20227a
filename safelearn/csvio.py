"""Joint, pose and solution CSV files (formats in docs/architecture.md), validated on read.

Joints: ``q1_rad,...,q6_rad``. Poses: ``x_m,y_m,z_m,qw,qx,qy,qz`` (tool point and
unit quaternion, scalar first, in the base frame), optionally after a first line
``# tool_mm: x,y,z`` saying which tool point (in the last link's frame) they are of.
Solutions: joints plus ``status``. Floats are written with full precision (``repr``).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputError
from .fileio import read_text

JOINT_HEADER = [f"q{i}_rad" for i in range(1, 7)]
POSE_HEADER = ["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"]
SOLUTION_HEADER = JOINT_HEADER + ["status"]
MAX_ROWS = 5_000_000


TOOL_COMMENT = "# tool_mm:"  # a pose file's first line may say which tool point it holds


def _read_table(path: str | Path, header: list[str]) -> np.ndarray:
    text = read_text(path)
    if text.startswith("#"):  # comment lines at the top (pose files: the tool point)
        lines = text.split("\n")
        k = next((i for i, x in enumerate(lines) if not x.startswith("#")), len(lines))
        text = "\n" * k + "\n".join(lines[k:])  # kept as blank lines: line numbers hold
    rows = list(csv.reader(io.StringIO(text)))
    rows = [r for r in rows if any(c.strip() for c in r)]
    got = [c.strip() for c in rows[0]]
    if got != header:
        raise InputError(path, "header", f"expected {','.join(header)}, got {','.join(got)}")
    if len(rows) < 2:
        raise InputError(path, None, "no data rows")
    if len(rows) - 1 > MAX_ROWS:
        raise InputError(path, None, f"{len(rows) - 1} rows, more than the {MAX_ROWS} allowed")
    out = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(path, f"line {i}", f"expected {len(header)} values, got {len(row)}")
        for j, cell in enumerate(row):
            try:
                x = float(cell)
            except ValueError:
                raise InputError(path, f"line {i}, {header[j]}",
                                 f"not a number: {cell.strip()[:20]!r}") from None
            if not math.isfinite(x):
                raise InputError(path, f"line {i}, {header[j]}", f"must be finite, got {x}")
            out[i - 2, j] = x
    return out


def read_joints(path: str | Path) -> np.ndarray:
    """Read a joint file. -> (n, 6) rad."""
    return _read_table(path, JOINT_HEADER)


def read_pose_tool(path: str | Path) -> np.ndarray | None:
    """The tool point (3,) m a pose file says its poses are of (its first line
    ``# tool_mm: x,y,z``, in the last link's frame), or None where it does not say."""
    text = read_text(path)
    first = text.split("\n", 1)[0].strip()
    if not first.startswith(TOOL_COMMENT):
        return None
    try:
        tool = np.array([float(x) for x in first[len(TOOL_COMMENT):].split(",")])
    except ValueError:
        tool = np.zeros(0)
    if tool.shape != (3,) or not np.isfinite(tool).all():
        raise InputError(path, "line 1", f"expected '{TOOL_COMMENT} x,y,z' (mm), got "
                                         f"{first[:60]!r}")
    return tool * 1e-3


def read_poses(path: str | Path) -> np.ndarray:
    """Read a pose file. -> (n, 4, 4) homogeneous tool poses, m.

    Quaternions must have unit norm to within 1e-3 (they are then normalised);
    a zero or far-from-unit quaternion is refused.
    """
    table = _read_table(path, POSE_HEADER)
    quat = table[:, 3:]
    norm = np.linalg.norm(quat, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-3)
    if bad.size:
        raise InputError(path, f"line {bad[0] + 2}, qw..qz",
                         f"quaternion norm is {norm[bad[0]]:.6g}, expected 1")
    T = np.tile(np.eye(4), (len(table), 1, 1))
    T[:, :3, 3] = table[:, :3]
    T[:, :3, :3] = Rotation.from_quat(quat / norm[:, None], scalar_first=True).as_matrix()
    return T


def _write(path: str | Path, header: list[str], rows: list[list[str]],
           comment: str | None = None) -> Path:
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        if comment is not None:
            fh.write(comment + "\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
    return path


def write_joints(path: str | Path, q: np.ndarray) -> Path:
    """Write joints (n, 6) rad."""
    return _write(path, JOINT_HEADER, [[repr(float(x)) for x in row] for row in np.atleast_2d(q)])


def poses_to_table(T: np.ndarray) -> np.ndarray:
    """(n, 4, 4) poses -> (n, 7) rows of x, y, z, qw, qx, qy, qz (qw >= 0)."""
    T = np.asarray(T).reshape(-1, 4, 4)
    quat = Rotation.from_matrix(T[:, :3, :3]).as_quat(scalar_first=True)
    quat = np.where(quat[:, :1] < 0, -quat, quat)
    return np.hstack([T[:, :3, 3], quat])


def write_poses(path: str | Path, T: np.ndarray, tool: np.ndarray | None = None) -> Path:
    """Write poses (n, 4, 4); with ``tool`` (3,) m, the tool point they are of on the first
    line (``# tool_mm: x,y,z``)."""
    table = poses_to_table(T)
    comment = None if tool is None else TOOL_COMMENT + " " + ",".join(
        f"{x * 1e3:.6g}" for x in np.asarray(tool, float))
    return _write(path, POSE_HEADER, [[repr(float(x)) for x in row] for row in table],
                  comment)


def write_solutions(path: str | Path, q: np.ndarray, status: list[str]) -> Path:
    """Write IK solutions: joints (n, 6) rad (NaN where there is none) and a status word."""
    rows = [[repr(float(x)) for x in row] + [s] for row, s in zip(np.atleast_2d(q), status,
                                                                   strict=True)]
    return _write(path, SOLUTION_HEADER, rows)
