"""Reading user files with validation at the boundary.

Each reader raises :class:`~safelearn.errors.InputError` naming the file and the
field; nothing downstream has to re-check types, shapes or finiteness.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, overload

import numpy as np
import yaml

from .errors import InputError

MAX_FILE_BYTES = 64 * 1024 * 1024  # refuse absurdly large inputs before parsing


def plain(value: Any) -> Any:
    """A JSON-ready copy of a result value: dataclasses through their ``to_json``, numpy
    arrays and scalars as lists and numbers, tuples as lists, mappings recursively."""
    if dataclasses.is_dataclass(value) and hasattr(value, "to_json"):
        return value.to_json()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    return value


class JsonResult:
    """Mixin of the frozen result dataclasses: ``to_json()`` is the mapping of the fields in
    their order (nested results, arrays and tuples made plain); a field declared with
    ``metadata={"omit_none": True}`` is left out while it is None."""

    def to_json(self) -> dict[str, Any]:
        out = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is None and f.metadata.get("omit_none"):
                continue
            out[f.name] = plain(value)
        return out


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Write a file so that a crash leaves either the old or the new content, never a torn
    one: write a temporary file beside it, fsync, then rename over it."""
    import os

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data.encode("utf-8") if isinstance(data, str) else data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def read_text(path: str | Path, limit: bool = True, empty: bool = False) -> str:
    """Return the UTF-8 text of ``path`` or raise InputError; ``limit``: refuse a file over
    MAX_FILE_BYTES (a user's input; a journal of months of work is not one); ``empty``:
    an empty file is its text, not an error."""
    p = Path(path)
    if not p.exists():
        raise InputError(p, None, "file not found")
    if p.is_dir():
        raise InputError(p, None, "is a directory, expected a file")
    size = p.stat().st_size
    if limit and size > MAX_FILE_BYTES:
        raise InputError(p, None, f"file is {size} bytes, more than the {MAX_FILE_BYTES} allowed")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(p, None, f"not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise InputError(p, None, f"cannot read: {exc.strerror}") from None
    if not empty and not text.strip():
        raise InputError(p, None, "file is empty")
    return text


def load_json_object(path: str | Path) -> dict[str, Any]:
    """Parse a JSON file whose top level must be an object."""
    import json

    try:
        data = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
        raise InputError(path, None, f"invalid JSON at line {exc.lineno}") from None
    if not isinstance(data, dict):
        raise InputError(path, None, "top level must be an object")
    return data


def resolve_named(name_or_path: str | Path, folder: Path, kind: str,
                  known_filter: Callable[[str], bool] = lambda stem: True) -> Path:
    """``NAME`` -> folder/NAME.yaml; an existing path (or a .yaml name) is used as is."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    candidate = folder / f"{name_or_path}.yaml"
    if candidate.exists():
        return candidate
    known = sorted(f.stem for f in folder.glob("*.yaml") if known_filter(f.stem))
    raise InputError(name_or_path, None, f"no such {kind} file or name; known {kind}s: {known}")


def load_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """Parse a YAML file whose top level must be a mapping."""
    text = read_text(path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(path, None, f"invalid YAML{where}") from None
    if not isinstance(data, dict):
        raise InputError(path, None, f"top level must be a mapping, got {type(data).__name__}")
    return data


class Fields:
    """Typed access to a mapping read from ``path``; errors name file and field."""

    def __init__(self, data: dict[str, Any], path: str | Path | None, prefix: str = "") -> None:
        self.data = data
        self.path = path
        self.prefix = prefix

    def _name(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def error(self, key: str, problem: str) -> InputError:
        return InputError(self.path, self._name(key), problem)

    def check_keys(self, allowed: set[str]) -> None:
        """Refuse unknown keys (a typo must not be silently ignored)."""
        for key in self.data:
            if key not in allowed:
                raise InputError(
                    self.path, self._name(str(key)),
                    f"unknown key; expected one of {sorted(allowed)}",
                )

    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    @overload
    def sub(self, key: str, required: Literal[True] = True) -> Fields: ...

    @overload
    def sub(self, key: str, required: bool) -> Fields | None: ...

    def sub(self, key: str, required: bool = True) -> Fields | None:
        if not self.has(key):
            if required:
                raise self.error(key, "missing")
            return None
        value = self.data[key]
        if not isinstance(value, dict):
            raise self.error(key, f"must be a mapping, got {type(value).__name__}")
        return Fields(value, self.path, f"{self._name(key)}.")

    def mappings(self, key: str, what: str, required: bool = False) -> list[Fields]:
        """The list of mappings under ``key`` (each as Fields named ``key[i].``); absent
        is an empty list unless ``required``."""
        if not self.has(key):
            if required:
                raise self.error(key, "missing")
            return []
        raw = self.data[key]
        if not isinstance(raw, list):
            raise self.error(key, f"must be a list of {what}")
        out = []
        for i, item in enumerate(raw):
            if not isinstance(item, dict):
                raise self.error(f"{key}[{i}]", "must be a mapping")
            out.append(Fields(item, self.path, f"{self._name(key)}[{i}]."))
        return out

    def string(self, key: str, default: str | None = None) -> str:
        if not self.has(key):
            if default is None:
                raise self.error(key, "missing")
            return default
        value = self.data[key]
        if not isinstance(value, str) or not value.strip():
            raise self.error(key, "must be a non-empty string")
        return value

    def number(self, key: str, default: float | None = None, *, low: float | None = None,
               high: float | None = None) -> float:
        if not self.has(key):
            if default is None:
                raise self.error(key, "missing")
            return default
        return as_number(self.data[key], self.path, self._name(key), low=low, high=high)

    def vector(self, key: str, length: int, default: Any = None, *, low: float | None = None,
               high: float | None = None) -> np.ndarray:
        if not self.has(key):
            if default is None:
                raise self.error(key, "missing")
            return np.array(default, dtype=float)
        return as_vector(self.data[key], length, self.path, self._name(key), low=low, high=high)


def as_number(value: Any, path: str | Path | None, field: str, *, low: float | None = None,
              high: float | None = None) -> float:
    """Validate one finite real number (bools are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(path, field, f"must be a number, got {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(path, field, f"must be finite, got {x}")
    if low is not None and x < low:
        raise InputError(path, field, f"must be >= {low}, got {x}")
    if high is not None and x > high:
        raise InputError(path, field, f"must be <= {high}, got {x}")
    return x


def as_vector(value: Any, length: int, path: str | Path | None, field: str, *,
              low: float | None = None, high: float | None = None) -> np.ndarray:
    """Validate a list of ``length`` finite numbers."""
    if not isinstance(value, (list, tuple)):
        raise InputError(path, field, f"must be a list of {length} numbers, got "
                         f"{type(value).__name__}")
    if len(value) != length:
        raise InputError(path, field, f"must have {length} entries, got {len(value)}")
    return np.array([as_number(v, path, f"{field}[{i}]", low=low, high=high)
                     for i, v in enumerate(value)], dtype=float)


class NpzArrays:
    """Typed access to the arrays of an NPZ file (read with ``allow_pickle=False``); errors
    name the file and the array. ``get(key, shape)`` checks the dtype, the shape (None:
    any length on that axis) and finiteness."""

    def __init__(self, path: Path) -> None:
        self.path = path
        if not path.exists():
            raise InputError(path, None, "file not found (a model is model.json + model.npz)")
        try:
            with np.load(path, allow_pickle=False) as z:
                self.data = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile/ValueError on damaged files
            raise InputError(path, None,
                             f"not a readable NPZ file ({type(exc).__name__})") from None

    def get(self, key: str, shape: tuple) -> np.ndarray:
        if key not in self.data:
            raise InputError(self.path, key, "missing array")
        a = self.data[key]
        if a.dtype.kind not in "fi":
            raise InputError(self.path, key, f"must hold numbers, got dtype {a.dtype}")
        if len(a.shape) != len(shape) or any(s is not None and s != t
                                             for s, t in zip(shape, a.shape, strict=True)):
            raise InputError(self.path, key, f"has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise InputError(self.path, key, "must be finite (NaN or inf found)")
        return a.astype(float)
