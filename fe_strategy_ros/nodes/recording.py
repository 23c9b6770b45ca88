"""The launcher's side of a recording: a temporary path per run, the check against what the
plants published, recovery of a cut file, and the rename into place.

A run records to ``.<name>.<race id>.part/<name>`` beside ``--record`` (the same name, so a bag
directory's files are named as they will be); only a finished race is renamed onto
``--record``, so a failed run never leaves (or reports) another run's data.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from fe_strategy_ros.core import record
from fe_strategy_ros.io.bag import read_mcap_messages, recover
from fe_strategy_ros.io.race_messages import race_from_messages


@dataclass
class RecordingCheck:
    path: Path | None  # what to publish (the recording, or its recovered copy)
    notes: list = field(default_factory=list)
    errors: list = field(default_factory=list)


def temp_path(record: str | Path, race_id: str) -> Path:
    dest = Path(record)
    folder = dest.parent / f".{dest.name}.{race_id}.part"
    folder.mkdir(parents=True, exist_ok=True)
    return folder / dest.name


def _mcap_file(path: Path) -> Path:
    """The MCAP file of a recording: itself, the one inside a bag directory, or the ``.part``
    file a killed writer left."""
    if path.is_dir():
        files = sorted(path.glob("*.mcap")) or sorted(path.glob("*.mcap.part"))
        if files:
            return files[0]
    if not path.exists() and path.with_name(path.name + ".part").exists():
        return path.with_name(path.name + ".part")
    return path


def _read(path: Path) -> tuple[list, Path, dict | None]:
    """Messages of a complete recording, or of its recovered copy (then the recover info)."""
    try:
        return read_mcap_messages(path), path, None
    except Exception:  # cut by a SIGKILL / frozen recorder: recover what it had
        if path.is_dir():  # a bag directory is recovered in place (io.bag.recover)
            info = recover(path)
            return read_mcap_messages(path), path, info
        fixed = path.with_name(path.name.removesuffix(".part") + ".recovered.mcap")
        info = recover(path, fixed)
        return read_mcap_messages(fixed), fixed, info


def car_messages(messages: list, prefix: str) -> list:
    """The messages of the car whose topics are ``<prefix>/<topic>`` (prefix ``""``: root)."""
    out = []
    for topic, msg, t in messages:
        head, _, leaf = topic.rpartition("/")
        if head == prefix:
            out.append(("/" + leaf, msg, t))
    return out


def check(tmp: Path, prefixes: dict[str, str], races: dict[str, dict]) -> RecordingCheck:
    """Read the run's recording; each car's recorded race must equal its plant's."""
    res = RecordingCheck(None)
    if not _mcap_file(tmp).exists():
        res.errors.append("the recorder wrote no recording")
        return res
    try:
        messages, res.path, info = _read(tmp if tmp.exists() else _mcap_file(tmp))
    except Exception as exc:
        res.errors.append(f"recording {tmp} unreadable even after recovery: {exc}")
        return res
    spans, incomplete = [], False
    for name, prefix in prefixes.items():
        mine = car_messages(messages, prefix)
        laps = sorted({int(m.lap_completed) for t, m, _ in mine if t == "/car_state"})
        spans.append(f"{name + ' ' if name else ''}laps "
                     + (f"{laps[0]}-{laps[-1]}" if laps else "none"))
        try:
            recorded = race_from_messages(mine)
        except ValueError:
            recorded = None
        plant = races.get(name)
        if recorded is not None and plant is None:
            races[name] = recorded
            res.notes.append(f"{name or 'the car'}: race taken from the recording (the plant "
                             f"wrote no result)")
        elif recorded is not None and not same_race(recorded, plant):
            res.errors.append(f"recording of {name or 'the car'} does not match what its plant "
                              f"published (race time {recorded['race_time_s']:.6f} s vs "
                              f"{plant['race_time_s']:.6f} s)")
        incomplete |= recorded is None
    if info is not None:
        res.notes.append(f"recording recovered: {info['messages']} messages, "
                         + ", ".join(spans))
    elif incomplete:
        res.notes.append(f"recording incomplete: {len(messages)} messages, " + ", ".join(spans))
    return res


def same_race(a: dict, b: dict) -> bool:
    """Is the recording ``a`` the race the plant ran (``b``)? Every recorded series of the race
    record (core.record.RECORDED), the race time and T0."""
    keys = ("race_time_s", "t0_c", *(s.name for s in record.RECORDED))
    return all(a.get(k) == b.get(k) for k in keys)


def publish(path: Path | None, dest: str | Path) -> None:
    """Rename the run's recording (file or bag directory) onto ``dest``."""
    if path is None or not path.exists():
        return
    dest = Path(dest)
    if path.is_dir() and dest.is_dir():
        old = dest.with_name(f".{dest.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dest, old)
        os.replace(path, dest)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(path, dest)


def keep_partial(path: Path | None, folder: Path) -> Path | None:
    if path is None or not path.exists():
        return None
    target = folder / ("partial_" + path.name)
    os.replace(path, target)
    return target


def discard(tmp: Path) -> None:
    """Remove what is left of the run's temporary recording (its ``.part`` folder)."""
    shutil.rmtree(tmp.parent, ignore_errors=True)
