"""The files shipped inside the package: robots/, drifts/ and scenes/ (package data), and
the versions of the libraries a run was made with.

They are found through :mod:`importlib.resources`, so an installed wheel finds them
from any directory. In the source tree, the top-level ``robots``, ``drifts`` and
``scenes`` are links to the same folders.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

KINDS = ("robots", "drifts", "scenes")


def data_dir(kind: str) -> Path:
    """Folder of the shipped ``robots``, ``drifts`` (deformations) or ``scenes``.

    The package is installed as plain files (pip installs wheels unpacked), so the
    resource is a real folder; a zipped install is refused with a clear message.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown data kind {kind!r}; expected one of {KINDS}")
    root = files("safelearn").joinpath("data", kind)
    path = Path(str(root))
    if not path.is_dir():  # pragma: no cover - only for a zipped install
        raise FileNotFoundError(f"the shipped {kind} are not a folder here ({root}); install "
                                "safelearn unzipped (pip install)")
    return path


def data_path(kind: str, name: str) -> Path:
    """A shipped file, e.g. ``data_path("drifts", "puma560_drift_geometric.yaml")``."""
    return data_dir(kind) / name


#: the distributions whose versions a run records (their import names differ: pin is
#: pinocchio, coal comes with it)
LIBRARIES = ("numpy", "scipy", "pin", "coal", "ompl", "trimesh", "matplotlib", "plotly",
             "pyyaml", "mujoco")


def library_versions() -> dict[str, str]:
    """Python's and each installed distribution of LIBRARIES' version ("absent" when it is
    not installed): what a run was made with, to make it again."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "absent"
    return out
