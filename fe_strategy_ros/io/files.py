"""Atomic output files: every file the tools write goes to a temporary file in the same folder
and is renamed into place, so a failed or interrupted run leaves the previous good file whole.

``atomic_path(path)`` yields a temporary path for writers that want a file name (numpy,
matplotlib, the MCAP writer); the rename happens only when the block ends without an exception.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from fe_strategy_ros.core.validation import ConfigError


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """A temporary sibling of ``path``; renamed onto ``path`` if the block succeeds."""
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=suffix or dest.suffix or ".tmp",
                               dir=dest.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, dest)
    finally:
        tmp_path.unlink(missing_ok=True)


def write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    return write_bytes(path, text.encode())


def json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def write_json(path: str | Path, data) -> Path:
    return write_text(path, json.dumps(data, indent=2, default=json_default) + "\n")


def write_csv(path: str | Path, rows: list[dict]) -> Path:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else [])
    w.writeheader()
    w.writerows(rows)
    return write_text(path, buf.getvalue())


def check_writable(path: str | Path, field: str, folder: bool = False) -> Path:
    """Refuse, before any work, an output path that cannot be written (names the field).

    A file path must not be an existing folder, and its folder must exist or be creatable and
    be writable; ``folder=True`` checks a folder the command will fill.
    """
    p = Path(path)
    if folder:
        if p.exists() and not p.is_dir():
            raise ConfigError(f"{field} = {str(p)!r}: exists and is not a folder, expected a "
                              f"folder to write into")
        parent = p
    else:
        if p.is_dir():
            raise ConfigError(f"{field} = {str(p)!r}: is a folder, expected a file path")
        parent = p.parent
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"{field} = {str(p)!r}: cannot write there ({probe} is not a "
                          f"writable folder)")
    return p


def save_params(path: str | Path, tables, **options) -> Path:
    """Write an A-ECMS params file (:func:`~fe_strategy_ros.strategies.aecms.params.params_yaml`
    options) atomically."""
    from fe_strategy_ros.strategies.aecms.params import params_yaml

    return write_text(path, params_yaml(tables, **options))


def save_track(track, path: str | Path, header: str = "", extra: dict | None = None) -> Path:
    """Write a track YAML atomically (:func:`~fe_strategy_ros.core.track.track_yaml`)."""
    from fe_strategy_ros.core.track import track_yaml

    return write_text(path, track_yaml(track, header, extra))
