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
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from fe_strategy_ros.core.validation import ConfigError


def _default_mode(path: Path) -> None:
    """Give a temporary file (mkstemp makes it 0600) the mode a plain ``open`` would."""
    umask = os.umask(0o022)
    os.umask(umask)
    if path.exists() and path.stat().st_mode & 0o777 == 0o600:
        os.chmod(path, 0o666 & ~umask)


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
        _default_mode(tmp_path)
        os.replace(tmp_path, dest)
    finally:
        tmp_path.unlink(missing_ok=True)


@contextlib.contextmanager
def output_set(folder: str | Path, names: list[str] | tuple[str, ...]) -> Iterator[dict[str, Path]]:
    """Temporary paths for the files of one output set (e.g. result.json, race.png, race.mcap).

    They are written into a hidden staging folder inside ``folder``. If the block succeeds,
    every file written is renamed into place and every member of ``names`` the block did not
    write is removed (a stale file from an earlier run); if it raises, ``folder`` is left
    exactly as it was. So the set in ``folder`` is always from one run.
    """
    dest = Path(folder)
    dest.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".staging.", dir=dest))
    try:
        yield {n: stage / n for n in names}
        for n in names:
            if (stage / n).is_dir():  # a folder member (a rosbag2 bag directory)
                _remove(dest / n)
                os.replace(stage / n, dest / n)
            elif (stage / n).is_file():
                if (dest / n).is_dir():
                    shutil.rmtree(dest / n)
                os.replace(stage / n, dest / n)
            else:
                _remove(dest / n)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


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


def check_writable(path: str | Path, field: str, folder: bool = False,
                   members: tuple[str, ...] | list[str] = ()) -> Path:
    """Refuse, before any work, an output path that cannot be written (names the field).

    A file path must not be an existing folder, and its folder must exist or be creatable and
    be writable; ``folder=True`` checks a folder the command will fill (with ``members``: the
    file names it will put there, none of which may be a folder).
    """
    p = Path(path)
    if folder:
        if p.exists() and not p.is_dir():
            raise ConfigError(f"{field} = {str(p)!r}: exists and is not a folder, expected a "
                              f"folder to write into")
        for name in members:
            if (p / name).is_dir():
                raise ConfigError(f"{field} = {str(p)!r}: {name} there is a folder, expected "
                                  f"a file (or nothing) of that name")
        parent = p
    else:
        if p.is_dir():
            raise ConfigError(f"{field} = {str(p)!r}: is a folder, expected a file path")
        parent = p.parent
    probe = parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"{field} = {str(p)!r}: cannot write there ({probe} is not a folder)")
    try:  # a real probe file: permissions, read-only mounts and pseudo file systems alike
        fd, tmp = tempfile.mkstemp(prefix=".probe.", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise ConfigError(f"{field} = {str(p)!r}: cannot write there ({probe}: "
                          f"{exc.strerror}); expected a path in a writable folder") from None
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
