"""Field validation shared by every config loader: each error names the field, value and range."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A config value is missing, of the wrong type or out of its allowed range."""


def _fmt_range(lo: float | None, hi: float | None) -> str:
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"[{lo_s}, {hi_s}]"


def require(mapping: Mapping[str, Any], key: str, where: str) -> Any:
    """Return ``mapping[key]`` or raise naming the missing field."""
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(mapping).__name__}")
    if key not in mapping:
        raise ConfigError(f"{where}.{key}: missing (required field)")
    return mapping[key]


def number(value: Any, field: str, lo: float | None = None, hi: float | None = None,
           integer: bool = False) -> float | int:
    """Validate one finite number within ``[lo, hi]`` (inclusive)."""
    kind = "an integer" if integer else "a number"
    allowed = f"{kind} in {_fmt_range(lo, hi)}"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{field} = {value!r}: wrong type {type(value).__name__}, "
                          f"expected {allowed}")
    if not math.isfinite(float(value)):  # before int(): int(nan) would raise ValueError
        raise ConfigError(f"{field} = {value!r}: not finite, expected {allowed}")
    if integer and float(value) != int(value):
        raise ConfigError(f"{field} = {value!r}: expected {allowed}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"{field} = {value!r}: out of range, expected {allowed}")
    return int(value) if integer else float(value)


def vector(value: Any, field: str, lo: float | None = None, hi: float | None = None,
           length: int | None = None, min_length: int = 1,
           increasing: bool = False) -> np.ndarray:
    """Validate a 1-D list of finite numbers (optionally strictly increasing breakpoints)."""
    arr = array(value, field, lo, hi, ndim=1)
    if length is not None and arr.size != length:
        raise ConfigError(f"{field}: has {arr.size} values, expected exactly {length}")
    if arr.size < min_length:
        raise ConfigError(f"{field}: has {arr.size} values, expected at least {min_length}")
    if increasing and np.any(np.diff(arr) <= 0):
        bad = int(np.argmax(np.diff(arr) <= 0))
        raise ConfigError(f"{field}: breakpoints must be strictly increasing, but "
                          f"{field}[{bad}] = {arr[bad]:g} >= {field}[{bad + 1}] = {arr[bad + 1]:g}")
    return arr


def array(value: Any, field: str, lo: float | None = None, hi: float | None = None,
          ndim: int | None = None, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Validate an n-D nested list of finite numbers."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{field}: expected numbers in {_fmt_range(lo, hi)}, "
                          f"got a ragged or non-numeric value") from None
    if isinstance(value, (str, bytes)) or arr.dtype == object:
        raise ConfigError(f"{field} = {value!r}: expected a list of numbers")
    if ndim is not None and arr.ndim != ndim:
        raise ConfigError(f"{field}: expected a {ndim}-D list, got {arr.ndim}-D")
    if shape is not None and arr.shape != shape:
        raise ConfigError(f"{field}: shape {arr.shape} does not match the breakpoints, "
                          f"expected {shape}")
    if not np.all(np.isfinite(arr)):
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ConfigError(f"{field}{list(idx)} = {arr[idx]}: not finite, expected numbers in "
                          f"{_fmt_range(lo, hi)}")
    for bound, bad in ((lo, arr < lo if lo is not None else None),
                       (hi, arr > hi if hi is not None else None)):
        if bound is not None and np.any(bad):
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ConfigError(f"{field}{list(idx)} = {arr[idx]:g}: out of range, expected "
                              f"numbers in {_fmt_range(lo, hi)}")
    return arr


def check_keys(mapping: Mapping[str, Any], allowed, where: str) -> None:
    """Refuse keys not in ``allowed`` (a misspelt key is an error, never silently ignored)."""
    unknown = sorted(str(k) for k in mapping if k not in allowed)
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key, expected one of "
                          f"{', '.join(sorted(allowed))}")


def _unique_key_loader():
    """A yaml SafeLoader that refuses a key repeated in one mapping (YAML keeps the last)."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        pass

    def construct_mapping(loader, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=True)
            if key in seen:
                mark = key_node.start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (line {mark.line + 1}); each key may "
                    f"appear once per mapping", mark)
            seen.add(key)
        return yaml.SafeLoader.construct_mapping(loader, node, deep)

    UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
                                    construct_mapping)
    return UniqueKeyLoader


def load_yaml_text(text: str, what: str = "YAML") -> Any:
    """Parse YAML text with duplicate keys refused; errors name ``what``."""
    import yaml

    try:
        return yaml.load(text, Loader=_unique_key_loader())  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what}: malformed YAML: {' '.join(str(exc).split())}") from None


def read_yaml(path, what: str) -> Any:
    """Parse a YAML file; a missing file, malformed YAML or a duplicate key raises naming
    ``what`` and the path."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} {path}: is a folder, expected a YAML file")
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {path}: not a text file (expected YAML)") from None
    return load_yaml_text(text, f"{what} {path}")
