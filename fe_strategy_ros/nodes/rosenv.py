"""Environment for ROS 2 processes started by this project (no ROS import needed).

Every node, test and CI run must keep DDS discovery on the loopback interface and use its own
``ROS_DOMAIN_ID`` so that concurrent runs on one machine do not see each other. ``ros_env`` builds
the environment for a node subprocess::

    env = ros_env()  # same domain for every call in this process
    subprocess.Popen(["plant_simulator", "--ros-args", ...], env=env)
"""

from __future__ import annotations

import atexit
import os
import random
import shutil
import sys
import tempfile

#: Domain ids handed out here: 1..100 (0 is the ROS default; ids above 101 can collide with
#: ephemeral ports on Linux).
DOMAIN_ID_MIN = 1
DOMAIN_ID_MAX = 100

#: Largest domain id ROS 2 accepts at all (Fast DDS port arithmetic, Linux).
_DOMAIN_ID_LIMIT = 232

_log_dir: str | None = None


def fresh_domain_id(rng: random.Random | None = None) -> int:
    """Return a new ``ROS_DOMAIN_ID`` in ``DOMAIN_ID_MIN..DOMAIN_ID_MAX``.

    The value mixes the process id with a random draw, so two runs started at the same moment
    are unlikely to share a domain. Pass ``rng`` for a reproducible value.
    """
    draw = (rng or random.SystemRandom()).randrange(1 << 30)
    span = DOMAIN_ID_MAX - DOMAIN_ID_MIN + 1
    return DOMAIN_ID_MIN + (os.getpid() + draw) % span


def pid_domain_id(pid: int | None = None) -> int:
    """Return the domain id derived from ``pid`` (default: this process), stable per process."""
    span = DOMAIN_ID_MAX - DOMAIN_ID_MIN + 1
    return DOMAIN_ID_MIN + (os.getpid() if pid is None else pid) % span


def _default_log_dir() -> str:
    """Return this process's ROS log folder: a temp folder made on first use, removed at exit."""
    global _log_dir
    if _log_dir is None:
        _log_dir = tempfile.mkdtemp(prefix="fe_strategy_ros_log_")
        atexit.register(shutil.rmtree, _log_dir, ignore_errors=True)
    return _log_dir


def _prefix_path(existing: str | None, prefix: str) -> str:
    """Add ``prefix`` at the end of an ``os.pathsep`` list unless it is in it: a sourced
    workspace (``install/setup.bash``) stays the overlay, as it is for the launcher itself."""
    parts = [p for p in (existing or "").split(os.pathsep) if p]
    return os.pathsep.join(parts if prefix in parts else [*parts, prefix])


def ros_env(domain_id: int | None = None, base: dict[str, str] | None = None) -> dict[str, str]:
    """Return a copy of ``base`` (default ``os.environ``) set up for a ROS 2 node subprocess.

    Applied settings:

    - ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (always: no multicast off the machine);
    - ``ROS_DOMAIN_ID``: ``domain_id`` if given, else the one in ``base``, else
      :func:`pid_domain_id` (so every call in one process agrees and its nodes see each other);
    - ``ROS_LOG_DIR``: kept if set in ``base``, else a temp folder made once per process and
      removed when it exits (set ``ROS_LOG_DIR`` yourself to keep the logs);
    - ``AMENT_PREFIX_PATH``: the running interpreter's prefix (the venv) added at the end if
      missing, so ``ament_index_python`` finds the packages installed there and a sourced
      colcon workspace still comes first;
    - ``PYTHONUNBUFFERED=1`` so child output arrives line by line.

    Raises ``ValueError`` for a domain id outside ``0..232``.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None:
        raw = env.get("ROS_DOMAIN_ID", "").strip()
        domain_id = int(raw) if raw else pid_domain_id()
    if not 0 <= domain_id <= _DOMAIN_ID_LIMIT:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..{_DOMAIN_ID_LIMIT}, got {domain_id}")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    if not env.get("ROS_LOG_DIR"):
        env["ROS_LOG_DIR"] = _default_log_dir()
    env["AMENT_PREFIX_PATH"] = _prefix_path(env.get("AMENT_PREFIX_PATH"), sys.prefix)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def force_loopback() -> None:
    """Call before ``rclpy.init`` in every node: DDS discovery stays on loopback even when a
    node is started by hand, outside ``tools/dev.sh`` and the launcher."""
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
