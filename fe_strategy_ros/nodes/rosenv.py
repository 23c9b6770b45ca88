"""Environment for ROS 2 processes started by this project (no ROS import needed).

The user's ROS environment wins: ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE`` and
``ROS_STATIC_PEERS`` are used as given when set. Only when unset:

- discovery defaults to ``LOCALHOST`` (no multicast off the machine);
- the launcher (:func:`race_env`) picks a free domain id and says which.

``ros_env`` builds the environment for a node subprocess::

    env = ros_env()  # same domain for every call in this process
    subprocess.Popen(["plant_simulator", "--ros-args", ...], env=env)
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import os
import random
import shutil
import socket
import sys
import tempfile

#: Domain ids handed out here: 1..100 (0 is the ROS default; ids above 101 can collide with
#: ephemeral ports on Linux).
DOMAIN_ID_MIN = 1
DOMAIN_ID_MAX = 100

#: Largest domain id ROS 2 accepts at all (Fast DDS port arithmetic, Linux).
_DOMAIN_ID_LIMIT = 232
#: the ROS variables a user sets to choose the graph's reach
USER_VARIABLES = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")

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


def _ports_free(domain_id: int) -> bool:
    """Fast DDS binds unicast ports 7400 + 250 d + 10 + 2 p (participant p): if the first two
    are taken on this machine, some participant already lives on the domain."""
    for port in (7410 + 250 * domain_id, 7412 + 250 * domain_id):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


class DomainClaim:
    """A domain id held for this process (an ``flock`` in the temp folder) until ``release``."""

    def __init__(self, domain_id: int, fh=None):
        self.domain_id, self._fh = domain_id, fh

    def release(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def claim_free_domain(rng: random.Random | None = None, tries: int = 200) -> DomainClaim:
    """A domain no launcher on this machine holds and no DDS participant here uses."""
    folder = os.path.join(tempfile.gettempdir(), "fe_strategy_ros_domains")
    os.makedirs(folder, exist_ok=True)
    rng = rng or random.Random()
    for _ in range(tries):
        d = fresh_domain_id(rng)
        fh = open(os.path.join(folder, f"{d}.lock"), "a")  # noqa: SIM115 (held while racing)
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        if _ports_free(d):
            return DomainClaim(d, fh)
        fh.close()
    raise RuntimeError("no free ROS domain id found in 1..100")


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


def parse_domain_id(raw) -> int:
    """An int in ``0..232`` from ``raw`` (ValueError naming ROS_DOMAIN_ID otherwise)."""
    try:
        value = int(str(raw).strip())
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID = {raw!r}: expected an integer in "
                         f"0..{_DOMAIN_ID_LIMIT}") from None
    if not 0 <= value <= _DOMAIN_ID_LIMIT:
        raise ValueError(f"ROS_DOMAIN_ID = {value}: expected an integer in "
                         f"0..{_DOMAIN_ID_LIMIT}")
    return value


def ros_env(domain_id: int | None = None, base: dict[str, str] | None = None) -> dict[str, str]:
    """Return a copy of ``base`` (default ``os.environ``) set up for a ROS 2 node subprocess.

    - ``ROS_DOMAIN_ID``: ``domain_id`` if given, else the one in ``base``, else
      :func:`pid_domain_id` (so every call in one process agrees and its nodes see each other);
    - ``ROS_AUTOMATIC_DISCOVERY_RANGE``: kept if set in ``base``, else ``LOCALHOST``;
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
        domain_id = parse_domain_id(raw) if raw else pid_domain_id()
    domain_id = parse_domain_id(domain_id)
    if not env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip():
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    if not env.get("ROS_LOG_DIR"):
        env["ROS_LOG_DIR"] = _default_log_dir()
    env["AMENT_PREFIX_PATH"] = _prefix_path(env.get("AMENT_PREFIX_PATH"), sys.prefix)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def race_env(domain_id: int | None = None, base: dict[str, str] | None = None):
    """``(env, claim, notes)`` for one launcher run.

    ``domain_id`` (the caller's choice) or the user's ``ROS_DOMAIN_ID`` is used as given; when
    both are unset a free domain is claimed (``claim.release()`` at the end of the run) and
    ``notes`` says which. Likewise for the discovery range.
    """
    base = dict(os.environ if base is None else base)
    notes, claim = [], None
    if domain_id is None and not base.get("ROS_DOMAIN_ID", "").strip():
        claim = claim_free_domain()
        domain_id = claim.domain_id
        notes.append(f"ROS_DOMAIN_ID unset: using free domain {domain_id}")
    if not base.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip():
        notes.append("ROS_AUTOMATIC_DISCOVERY_RANGE unset: using LOCALHOST")
    return ros_env(domain_id, base), claim, notes


def default_loopback(environ=None) -> str | None:
    """Call before ``rclpy.init`` in every node: when ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is unset
    (and the deprecated ``ROS_LOCALHOST_ONLY`` too), use ``LOCALHOST``. A value the user set is
    kept. Returns a note when the default was applied."""
    environ = os.environ if environ is None else environ
    if environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip() or \
            environ.get("ROS_LOCALHOST_ONLY", "").strip():
        return None
    environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return "ROS_AUTOMATIC_DISCOVERY_RANGE unset: using LOCALHOST"


@contextlib.contextmanager
def released(claim: DomainClaim | None):
    try:
        yield claim
    finally:
        if claim is not None:
            claim.release()
