"""Field validation shared by every config loader: each error names the field, value and range."""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

#: A message longer than this is cut (a huge value quoted in an error is no help).
MESSAGE_MAX_CHARS = 2000


class ConfigError(ValueError):
    """A config value is missing, of the wrong type or out of its allowed range. Its text is
    printable (no terminal escapes or control characters) and at most MESSAGE_MAX_CHARS."""

    def __init__(self, message: object = "", *args):
        super().__init__(printable(message, MESSAGE_MAX_CHARS, keep_newlines=True), *args)


def printable(text: object, limit: int | None = 200, keep_newlines: bool = False) -> str:
    """``text`` safe for a terminal: ANSI/OSC escape sequences and control characters shown
    as ``\\xNN`` (never interpreted), cut to ``limit`` characters (saying how many more)."""
    s = str(text)
    if not s.isprintable():
        s = "".join(c if c.isprintable() or (keep_newlines and c == "\n")
                    else c.encode("unicode_escape").decode("ascii") for c in s)
    if limit is not None and len(s) > limit:
        s = f"{s[:limit]}... ({len(s) - limit} more characters)"
    return s


def path_name(value: Any, field: str, max_chars: int = 100) -> str:
    """A name that goes into a file name: a non-empty printable string without path
    separators, not ``.`` or ``..``, at most ``max_chars`` characters."""
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{field} = {value!r}: expected a non-empty string")
    bad = ("/" in value or "\\" in value or value in (".", "..") or not value.isprintable()
           or len(value) > max_chars or value != value.strip())
    if bad:
        raise ConfigError(f"{field} = {value!r}: expected a name of at most {max_chars} "
                          f"printable characters without path separators ('/', '\\\\'), "
                          f"surrounding spaces, or '.'/'..' (it names output files)")
    return value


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


# -- YAML read with limits ------------------------------------------------------------------
# Every config file, params file and a bag's embedded track. A file must be a regular file (a
# named pipe, /dev/zero or a socket is refused at once: opened non-blocking and checked with
# fstat before a byte is read) of at most MAX_BYTES. The text is parsed by a SafeLoader that
# refuses a key repeated in one mapping, nesting deeper than MAX_DEPTH, more than MAX_ALIASES
# aliases, a recursive alias, and a document whose aliases expand to more than MAX_NODES nodes
# (a "billion laughs" bomb of under 2 KB is refused after composing a few hundred nodes).
MAX_BYTES = 4 * 2**20  # the shipped files are under 20 KB
MAX_DEPTH = 64
MAX_ALIASES = 1000
MAX_NODES = 1_000_000  # nodes after expanding every alias


class _Limits(yaml.YAMLError):
    """A limit crossed while composing (turned into a ConfigError by :func:`load_yaml_text`)."""


class LimitedLoader(yaml.SafeLoader):
    """SafeLoader with duplicate keys refused and the composer's size counted."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0
        self._aliases = 0
        self._nodes = 0
        self._weight: dict[int, int] = {}  # id(node) -> its expanded node count

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise _Limits(f"more than {MAX_ALIASES} aliases (*name)")
            node = super().compose_node(parent, index)
            if id(node) not in self._weight:
                raise _Limits(f"alias *{self.anchor_name(node)} refers to a node that "
                              f"contains it (a recursive alias)")
            self._nodes += self._weight[id(node)]
        else:
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise _Limits(f"nested deeper than {MAX_DEPTH} levels")
            before = self._nodes
            node = super().compose_node(parent, index)
            self._nodes += 1
            self._weight[id(node)] = self._nodes - before
            self._depth -= 1
        if self._nodes > MAX_NODES:
            raise _Limits(f"its aliases expand to more than {MAX_NODES:,} values (an alias "
                          f"bomb?)")
        return node

    def anchor_name(self, node) -> str:
        return next((a for a, n in self.anchors.items() if n is node), "?")

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    dup = key in seen
                except TypeError:  # an unhashable key: SafeLoader reports it below
                    break
                if dup:
                    mark = key_node.start_mark
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r} (line {mark.line + 1}); each key "
                        f"may appear once per mapping", mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


def load_yaml_text(text: str, what: str = "YAML") -> Any:
    """Parse YAML text within the limits (size, aliases, nesting) with duplicate keys refused;
    every failure a ConfigError naming ``what``."""
    if len(text) > MAX_BYTES:
        raise ConfigError(f"{what}: {len(text):,} characters, expected at most "
                          f"{MAX_BYTES:,} (a config file)")
    try:
        loader = LimitedLoader(text)
    except yaml.YAMLError as exc:  # the reader refuses control characters at once
        raise ConfigError(f"{what}: malformed YAML: {' '.join(str(exc).split())}") from None
    try:
        return loader.get_single_data()
    except _Limits as exc:
        raise ConfigError(f"{what}: refused, {exc}; expected a plain config file") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what}: malformed YAML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise ConfigError(f"{what}: refused, nested too deeply") from None
    finally:
        loader.dispose()


def file_kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_regular(path: str | Path, what: str, max_bytes: int = MAX_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; anything else (missing, a folder,
    a pipe, a device) a ConfigError naming ``what`` and the path, without blocking."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot read ({exc.strerror})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise ConfigError(f"{what} {path}: is {file_kind(st.st_mode)}, expected a regular "
                          f"file")
    with os.fdopen(fd, "rb") as fh:
        if st.st_size > max_bytes:
            raise ConfigError(f"{what} {path}: {st.st_size:,} bytes, expected at most "
                              f"{max_bytes:,}")
        try:
            data = fh.read(max_bytes + 1)
        except OSError as exc:
            raise ConfigError(f"{what} {path}: cannot read ({exc.strerror})") from None
    if len(data) > max_bytes:  # grew while read
        raise ConfigError(f"{what} {path}: more than {max_bytes:,} bytes")
    return data


def read_yaml(path, what: str) -> Any:
    """Parse a YAML file within the limits; a missing or non-regular file (a pipe, a device),
    malformed YAML, a duplicate key or an alias bomb raises naming ``what`` and the path."""
    data = read_regular(path, what)
    try:
        text = data.decode()
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {path}: not a text file (expected YAML)") from None
    return load_yaml_text(text, f"{what} {path}")
