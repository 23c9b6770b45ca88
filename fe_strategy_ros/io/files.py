"""Atomic output files: every file the tools write goes to a temporary file in the same folder
and is renamed into place, so a failed or interrupted run leaves the previous good file whole.

``atomic_path(path)`` yields a temporary path for writers that want a file name (numpy,
matplotlib, the MCAP writer); the rename happens only when the block ends without an exception.

What an output path may be (:func:`output_target`, checked by :func:`check_writable` before the
work and again by every writer): a regular file or nothing; a device node, a named pipe or a
socket is refused (``--json /dev/null`` never replaces the device); a symlink is followed (the
file it points to is replaced, the link stays; a dangling link is refused, like ``cp``); every
name at most the file system's NAME_MAX and the path at most PATH_MAX; never one of the
command's inputs (:func:`check_not_input`).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from fe_strategy_ros.core.validation import ConfigError, file_kind


def _default_mode(path: Path) -> None:
    """Give a temporary file (mkstemp makes it 0600) the mode a plain ``open`` would."""
    umask = os.umask(0o022)
    os.umask(umask)
    if path.exists() and path.stat().st_mode & 0o777 == 0o600:
        os.chmod(path, 0o666 & ~umask)


def output_target(path: str | Path, field: str = "output") -> Path:
    """The file an output path writes: ``path``, or the file a symlink points to. Refuses a
    device, pipe or socket, a dangling link and a name or path too long (ConfigError)."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    probe = parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        name_max = os.pathconf(probe, "PC_NAME_MAX")
        path_max = os.pathconf(probe, "PC_PATH_MAX")
    except (OSError, ValueError):
        name_max, path_max = 255, 4096
    long = next((part for part in p.parts if len(os.fsencode(part)) > name_max), None)
    if long is not None or len(os.fsencode(os.path.abspath(p))) >= path_max:
        what = (f"the name {long[:40]!r}... is {len(os.fsencode(long))} bytes" if long else
                f"the path is {len(os.fsencode(os.path.abspath(p)))} bytes")
        raise ConfigError(f"{field} = {str(p)[:80]!r}...: {what}, expected at most "
                          f"{name_max} bytes a name and {path_max} a path")
    if p.is_symlink():
        real = Path(os.path.realpath(p))
        if not real.exists():
            raise ConfigError(f"{field} = {str(p)!r}: a symlink to {str(real)!r}, which does "
                              f"not exist (a dangling link is not written through)")
        p = real
    try:
        st = os.stat(p)
    except FileNotFoundError:
        return p
    except OSError as exc:
        raise ConfigError(f"{field} = {str(p)!r}: cannot check ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode) and not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{field} = {str(path)!r}: is {file_kind(st.st_mode)}, expected a "
                          f"regular file (or a new name) to write")
    return p


def check_not_input(outputs: dict[str, object], inputs: dict[str, object]) -> None:
    """Refuse an output that is one of the inputs (``--json X.yaml`` where X.yaml is the
    ``--track``), or an input inside an output folder that the command replaces. Values may be
    None (an option not given) or a list of paths."""
    def paths(value):
        items = value if isinstance(value, (list, tuple)) else [value]
        return [Path(v) for v in items if v not in (None, "")]

    real_in = {os.path.realpath(p): (f, p) for f, v in inputs.items() for p in paths(v)
               if p.exists()}
    for field, value in outputs.items():
        for out in paths(value):
            real = os.path.realpath(out)
            hit = real_in.get(real)
            if hit is not None:
                raise ConfigError(f"{field} = {str(out)!r}: is the input {hit[0]} "
                                  f"({str(hit[1])!r}); writing it would destroy the input, "
                                  f"expected another path")


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """A temporary sibling of ``path`` (of the file a symlink points to); renamed onto it if
    the block succeeds. A device or other non-regular file is refused, never replaced."""
    dest = output_target(path)
    if dest.is_dir():
        raise ConfigError(f"output = {str(path)!r}: is a folder, expected a file path")
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name[:80]}.",
                               suffix=suffix or dest.suffix[:20] or ".tmp", dir=dest.parent)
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
        targets = {n: output_target(dest / n, n) for n in names  # all checked before any move
                   if (stage / n).is_file() and not (dest / n).is_dir()}
        for n in names:
            if (stage / n).is_dir():  # a folder member (a rosbag2 bag directory)
                _remove(dest / n)
                os.replace(stage / n, dest / n)
            elif n in targets and targets[n].parent.resolve() != dest.resolve():
                with atomic_path(targets[n]) as tmp:  # a symlink out of the folder: followed
                    shutil.copyfile(stage / n, tmp)
            elif (stage / n).is_file():
                if (dest / n).is_dir():
                    shutil.rmtree(dest / n)
                os.replace(stage / n, targets.get(n, dest / n))
            else:
                _remove(dest / n)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def staged_pair(record: str | Path, json_path: str | Path | None) -> Iterator[dict]:
    """One set of a recording (a file or a bag folder, written by others) and a JSON.

    Yields ``{"record": staged path, "commit": commit(doc)}``: the recording is written to
    ``record``'s name in a hidden staging folder beside it; ``commit(doc)`` writes the JSON
    (when ``json_path``) to a temporary file and only then renames both into place, so a full
    disk or a failed run leaves the earlier pair as it was. A run that never commits leaves
    its recording as ``<name>.failed`` (returned by ``commit``'s absence in ``kept``)."""
    dest = Path(record)
    dest.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{dest.name[:80]}.staging.", dir=dest.parent))
    state = {"record": stage / dest.name, "kept": None, "done": False}

    def commit(doc) -> None:
        staged = state["record"]
        if json_path is None:
            _move_into_place(staged, dest)
        else:
            with atomic_path(json_path) as tmp:
                with open(tmp, "w") as fh:
                    fh.write(json.dumps(doc, indent=2, default=json_default) + "\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                _move_into_place(staged, dest)  # JSON complete: both renamed now
        state["done"] = True

    state["commit"] = commit
    try:
        yield state
    finally:
        staged = state["record"]
        try:
            if not state["done"] and os.path.lexists(staged):
                failed = dest.with_name(f"{dest.stem}.failed{dest.suffix}")
                _remove(failed)
                os.replace(staged, failed)
                state["kept"] = failed
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def _move_into_place(staged: Path, dest: Path) -> None:
    if not staged.exists():
        return
    if staged.is_dir():
        _remove(dest)
    os.replace(staged, dest)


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
    """``rows`` as CSV: every key of any row is a column (in order of first appearance), blank
    where a row lacks it."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(dict.fromkeys(k for r in rows for k in r)),
                       restval="")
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
    output_target(p, field)
    for name in members:
        output_target(p / name, f"{field} ({name})")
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


#: Options that name outputs / inputs, by argparse ``dest`` (checked for every command).
OUTPUT_OPTIONS = ("json", "out", "record", "report", "logs")
INPUT_OPTIONS = ("track", "tracks", "params", "race_params", "bag")
#: (command, output, input) pairs where writing the input is the command's job.
IN_PLACE = {("fit", "out", "track")}


def check_outputs_of(args) -> None:
    """:func:`check_not_input` on a parsed command line (a track name resolved to its file;
    ``--checkpoint`` is an input with ``--resume``, else an output)."""
    from fe_strategy_ros.core.track import resolve_track_path

    def value(dest):
        v = getattr(args, dest, None)
        if dest == "tracks" and isinstance(v, str):
            v = [x.strip() for x in v.split(",") if x.strip()]
        if dest in ("track", "tracks") and v:
            v = [str(resolve_track_path(x)) for x in (v if isinstance(v, list) else [v])]
        return v

    command = getattr(args, "command", "")
    resume = bool(getattr(args, "resume", False))
    ins = {f"--{d.replace('_', '-')}": value(d) for d in INPUT_OPTIONS}
    outs = {f"--{d.replace('_', '-')}": value(d) for d in OUTPUT_OPTIONS}
    (ins if resume else outs)["--checkpoint"] = getattr(args, "checkpoint", None)
    for cmd, out, inp in IN_PLACE:
        if cmd == command and outs.get(f"--{out}") is not None:
            ins.pop(f"--{inp}", None)
    check_not_input(outs, ins)
