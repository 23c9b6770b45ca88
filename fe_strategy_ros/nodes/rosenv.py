"""Environment for ROS 2 processes started by this project (no ROS import needed).

The user's ROS environment wins: ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE`` and
``ROS_STATIC_PEERS`` are used as given when set (and valid: :func:`check_user_env` refuses a
garbage value naming the variable). Only when unset:

- discovery defaults to ``LOCALHOST`` (no multicast off the machine);
- with no DDS settings of the user's (``ROS_STATIC_PEERS``, a discovery range other than
  ``LOCALHOST``, ``ROS_LOCALHOST_ONLY``, ``FASTRTPS_DEFAULT_PROFILES_FILE``, ``FASTDDS_*``,
  another ``RMW_IMPLEMENTATION``), Fast DDS gets the shipped profile
  ``config/dds/fastdds_loopback.xml``: its transports (UDPv4, shared memory) bound to
  127.0.0.1 only, not only its discovery (the range is then ``SYSTEM_DEFAULT``: rmw's
  ``LOCALHOST`` adds a UDP transport on every interface, the profile does loopback itself);
- the launcher (:func:`race_env`) picks a free domain id and says which.

``ros_env`` builds the environment for a node subprocess::

    env = ros_env()  # same domain for every call in this process
    subprocess.Popen(["plant_simulator", "--ros-args", ...], env=env)
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import ipaddress
import os
import random
import re
import shutil
import socket
import sys
import tempfile
from pathlib import Path

#: Domain ids handed out here: 1..100 (0 is the ROS default; ids above 101 can collide with
#: ephemeral ports on Linux).
DOMAIN_ID_MIN = 1
DOMAIN_ID_MAX = 100

#: Largest domain id ROS 2 accepts at all (Fast DDS port arithmetic, Linux).
_DOMAIN_ID_LIMIT = 232
#: the ROS variables a user sets to choose the graph's reach
USER_VARIABLES = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")

#: the values ROS 2 (rcl) takes for ROS_AUTOMATIC_DISCOVERY_RANGE
DISCOVERY_RANGES = ("OFF", "LOCALHOST", "SUBNET", "SYSTEM_DEFAULT")
#: rmw's limit on one ROS_STATIC_PEERS entry (RMW_DISCOVERY_OPTIONS_STATIC_PEERS_MAX_LENGTH)
STATIC_PEER_MAX_CHARS = 256
_HOST_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")
#: Fast DDS profile variables: any of them set means the user configures DDS
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
LOOPBACK_PROFILE = ("dds", "fastdds_loopback.xml")

_log_dir: str | None = None


def check_user_env(environ=None) -> None:
    """ValueError naming the variable for a ROS_AUTOMATIC_DISCOVERY_RANGE rcl would not take,
    or a ROS_STATIC_PEERS entry that is neither an IP address nor a host name."""
    environ = os.environ if environ is None else environ
    rng = environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "")
    if rng.strip() and rng not in DISCOVERY_RANGES:
        raise ValueError(f"ROS_AUTOMATIC_DISCOVERY_RANGE = {rng!r}: expected one of "
                         f"{', '.join(DISCOVERY_RANGES)} (or unset)")
    peers = environ.get("ROS_STATIC_PEERS", "")
    if not peers.strip():
        return
    for i, peer in enumerate(peers.split(";")):
        why = _bad_peer(peer.strip())
        if why:
            raise ValueError(f"ROS_STATIC_PEERS = {_short(peers)}: entry {i} {_short(peer)} "
                             f"{why}; expected IP addresses or host names separated by ';'")


def _short(text: str, limit: int = 80) -> str:
    shown = text if len(text) <= limit else text[:limit] + "..."
    return ascii(shown)


def _bad_peer(peer: str) -> str:
    if not peer:
        return "is empty"
    if len(peer) >= STATIC_PEER_MAX_CHARS:
        return f"is {len(peer)} characters (at most {STATIC_PEER_MAX_CHARS - 1})"
    try:
        ipaddress.ip_address(peer)
        return ""
    except ValueError:
        pass
    labels = peer.rstrip(".").split(".")
    if len(peer) > 253 or not all(_HOST_LABEL.match(x) for x in labels) or \
            labels[-1].isdigit():
        return "is not an IP address or a host name"
    return ""


def wants_own_dds(environ) -> str:
    """The first user DDS setting in ``environ`` (then the loopback profile is not applied)."""
    for name in PROFILE_VARIABLES:
        if environ.get(name, "").strip():
            return name
    for name in environ:
        if name.startswith("FASTDDS_") and environ[name].strip():
            return name
    if environ.get("ROS_STATIC_PEERS", "").strip():
        return "ROS_STATIC_PEERS"
    if environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST").strip() not in \
            ("LOCALHOST", ""):
        return "ROS_AUTOMATIC_DISCOVERY_RANGE"
    if environ.get("ROS_LOCALHOST_ONLY", "").strip():
        return "ROS_LOCALHOST_ONLY"
    rmw = environ.get("RMW_IMPLEMENTATION", "").strip()
    if rmw and rmw != "rmw_fastrtps_cpp":
        return "RMW_IMPLEMENTATION"
    return ""


def loopback_profile() -> Path:
    from fe_strategy_ros.core import resources

    return resources.config_path(*LOOPBACK_PROFILE)


def default_loopback_transports(environ) -> str | None:
    """Point Fast DDS at the loopback profile unless the user configures DDS; a note if so."""
    if wants_own_dds(environ):
        return None
    profile = loopback_profile()
    if not profile.is_file():
        return None
    environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    # rmw's LOCALHOST range adds a transport of its own on every interface: leave discovery
    # to the profile (unicast to 127.0.0.1, which LOCALHOST peers answer too)
    environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return f"no DDS settings: transports and discovery on loopback only ({profile.name})"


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
    check_user_env(env)
    if domain_id is None:
        raw = env.get("ROS_DOMAIN_ID", "").strip()
        domain_id = parse_domain_id(raw) if raw else pid_domain_id()
    domain_id = parse_domain_id(domain_id)
    if not env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip():
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    default_loopback_transports(env)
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
    check_user_env(base)
    notes, claim = [], None
    if domain_id is None and not base.get("ROS_DOMAIN_ID", "").strip():
        claim = claim_free_domain()
        domain_id = claim.domain_id
        notes.append(f"ROS_DOMAIN_ID unset: using free domain {domain_id}")
    if not base.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip():
        notes.append("ROS_AUTOMATIC_DISCOVERY_RANGE unset: using LOCALHOST")
    env = ros_env(domain_id, base)
    if env.get("FASTRTPS_DEFAULT_PROFILES_FILE") != base.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        notes.append("no DDS settings of yours: Fast DDS transports on loopback only")
    return env, claim, notes


@contextlib.contextmanager
def claim_root(domain_id: int, root: str):
    """Hold ``root`` on ``domain_id`` for this run (an ``flock``); a second run asking for
    the same root namespace on the same domain is refused (ConfigError, exit 2)."""
    from fe_strategy_ros.core.validation import ConfigError

    folder = os.path.join(tempfile.gettempdir(), "fe_strategy_ros_domains")
    os.makedirs(folder, exist_ok=True)
    tag = re.sub(r"[^A-Za-z0-9_]", "_", root.strip("/")) or "_global"
    path = os.path.join(folder, f"{domain_id}.root.{tag}.lock")
    fh = open(path, "a+")  # noqa: SIM115 (held while racing)
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read().strip() or "another process"
        fh.close()
        raise ConfigError(f"--root/--namespace = {root or '/'!r}: a race with this root "
                          f"namespace already runs on ROS domain {domain_id} ({holder}); "
                          f"give another --root, or wait for it to finish") from None
    try:
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}")
        fh.flush()
        yield
    finally:  # removed while still held, and the folder if it is empty: nothing left behind
        with contextlib.suppress(OSError):
            os.unlink(path)
        fh.close()
        with contextlib.suppress(OSError):
            os.rmdir(folder)


def default_loopback(environ=None) -> str | None:
    """Call before ``rclpy.init`` in every node: when ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is unset
    (and the deprecated ``ROS_LOCALHOST_ONLY`` too), use ``LOCALHOST``. A value the user set is
    kept. Returns a note when the default was applied."""
    environ = os.environ if environ is None else environ
    transports = default_loopback_transports(environ)  # before the range is set here
    if environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip() or \
            environ.get("ROS_LOCALHOST_ONLY", "").strip():
        return transports
    environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return "ROS_AUTOMATIC_DISCOVERY_RANGE unset: using LOCALHOST" + \
        (f"; {transports}" if transports else "")


@contextlib.contextmanager
def released(claim: DomainClaim | None):
    try:
        yield claim
    finally:
        if claim is not None:
            claim.release()
