"""Where the package's data lives: the one function that finds ``config/`` (tracks, shipped
A-ECMS tables, node params, Foxglove layout), and the one that finds its node executables.

Installed (colcon, pip, a wheel), the data is in the package's share directory,
``<prefix>/share/fe_strategy_ros/config``, found through the ament index
(``ament_index_python``, i.e. ``AMENT_PREFIX_PATH``) and, failing that, under the running
interpreter's prefix. An editable checkout is the fallback: the ``config/`` beside the source
tree. Nothing else in the package looks next to a source file.
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

PACKAGE = "fe_strategy_ros"


@functools.cache
def config_dir() -> Path:
    """The ``config/`` folder of this package (share directory first, checkout last)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)) / "config")
    except Exception:  # no AMENT_PREFIX_PATH, or the package is not in the index
        pass
    candidates.append(Path(sys.prefix) / "share" / PACKAGE / "config")
    candidates.append(Path(__file__).resolve().parents[2] / "config")  # editable checkout
    for path in candidates:
        if (path / "tracks").is_dir():
            return path
    return candidates[-1]


#: the track every command and node runs when none is given
DEFAULT_TRACK = "marrakesh"


def shipped_dirs() -> list[Path]:
    """Folders that hold what the package ships (its ``config/`` wherever it is found, the
    share directory, the package's own code), resolved: no command writes there by default."""
    dirs = [config_dir(), Path(sys.prefix) / "share" / PACKAGE,
            Path(__file__).resolve().parents[2] / "config", Path(__file__).resolve().parents[1]]
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(PACKAGE)))
    except Exception:  # no AMENT_PREFIX_PATH, or the package is not in the index
        pass
    return sorted({d.resolve() for d in dirs})


def config_path(*parts: str) -> Path:
    """A file under :func:`config_dir`, e.g. ``config_path("tracks", "marrakesh.yaml")``."""
    return config_dir().joinpath(*parts)


def tracks_dir() -> Path:
    return config_path("tracks")


def default_aecms_params(track: str = DEFAULT_TRACK, preset: str = "paper") -> Path:
    """The shipped A-ECMS tables for a track and race format:
    ``aecms_<track>_<preset>.yaml`` (``preset``: the regulations' preset,
    ``Regulations.preset``), else the track's paper-rules tables ``aecms_<track>.yaml``, else
    Marrakesh's (which the strategist then refuses on another track, naming the calibrate
    command)."""
    names = ([] if preset == "paper" else [f"aecms_{track}_{preset}.yaml"]) + \
        [f"aecms_{track}.yaml", "aecms_marrakesh.yaml"]
    for name in names:
        if config_path(name).is_file():
            return config_path(name)
    return config_path(names[-1])


def race_params() -> Path:
    """Node params of the race graph (``config/race_params.yaml``)."""
    return config_path("race_params.yaml")


def node_defaults(node: str) -> dict:
    """``node``'s parameter defaults: its ``/**/<node>`` section of :func:`race_params`, what
    the launcher and ``--help`` read (the nodes' declared defaults are tested equal to it)."""
    import yaml

    doc = yaml.safe_load(race_params().read_text()) or {}
    return dict((doc.get(f"/**/{node}") or {}).get("ros__parameters") or {})


def executable(script: str) -> Path | None:
    """An installed console script of this package, e.g. ``executable("plant_simulator")``.

    A colcon install puts them in ``<prefix>/lib/fe_strategy_ros/`` (setup.cfg; what ``ros2 run``
    and launch look up), the prefix found through the ament index; pip (the venv) in
    ``<sys.prefix>/bin``. None if neither holds it.
    """
    candidates = []
    try:
        from ament_index_python.packages import get_package_prefix

        candidates.append(Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / script)
    except Exception:  # no AMENT_PREFIX_PATH, or the package is not in the index
        pass
    candidates.append(Path(sys.prefix) / "bin" / script)
    for path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return path
    return None
