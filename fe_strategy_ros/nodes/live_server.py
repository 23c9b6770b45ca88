"""Where the live relay (``foxglove_bridge``) may listen, checked before any node starts.

Loopback unless told otherwise: a host that is not a loopback address serves the whole race's
telemetry, unauthenticated and unencrypted, to anyone who can reach the port, so it needs
``allow_remote`` (``--live-allow-remote``) and is warned about. The safe way to show a race on
another machine (a pit-wall screen) is an SSH tunnel to the loopback server (README). The port
is test-bound here: in use, not allowed, out of range or a host this machine does not have is
a ConfigError naming the field, at once; port 0 becomes the free port the test bind got.
"""

from __future__ import annotations

import errno
import ipaddress
import socket

from fe_strategy_ros.core.validation import ConfigError

REMOTE_WARNING = ("live server on {url} is reachable from other machines: anyone who can "
                  "reach port {port} sees the race's telemetry (no authentication, no "
                  "encryption); an SSH tunnel to a loopback server is the safe way (README)")


def _addresses(host: str) -> list[tuple]:
    try:
        return socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError, ValueError) as exc:
        raise ConfigError(f"live host = {host!r}: not an address or name this machine can "
                          f"resolve ({exc})") from None


def is_loopback(host: str) -> bool:
    """Every address ``host`` resolves to is a loopback address."""
    addrs = _addresses(host)
    return all(ipaddress.ip_address(a[4][0].split("%")[0]).is_loopback for a in addrs)


def check_live(live: dict) -> tuple[dict, list[str]]:
    """The live settings with a concrete port, and the warnings to print. ConfigError: a port
    outside [0, 65535], a host that does not resolve or is not this machine's, a port in use or
    not allowed, a non-loopback host without ``allow_remote``."""
    host, port = live.get("host", "127.0.0.1"), live.get("port", 8765)
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(f"live port = {port!r}: expected an integer in [0, 65535] (0: any "
                          f"free port)")
    if not isinstance(host, str) or not host:
        raise ConfigError(f"live host = {host!r}: expected an address or host name")
    remote = not is_loopback(host)
    if remote and not live.get("allow_remote", False):
        raise ConfigError(
            f"live host = {host!r}: not a loopback address, so anyone who can reach the port "
            f"would see the race's telemetry; add --live-allow-remote to serve it anyway, or "
            f"keep 127.0.0.1 and reach it through an SSH tunnel (README: live view)")
    bound = _test_bind(host, port)
    out = {**live, "host": host, "port": bound}
    url = f"ws://{host}:{bound}"
    return out, ([REMOTE_WARNING.format(url=url, port=bound)] if remote else [])


def _test_bind(host: str, port: int) -> int:
    """Bind (and release) ``host:port`` as the server will; the port bound."""
    family, kind, proto, _n, addr = _addresses(host)[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server's listener
        try:
            s.bind((addr[0], port, *addr[2:]))
            s.listen(1)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ConfigError(f"live port = {port}: already in use on {host} (another "
                                  f"live race or program); choose another --live-port, or 0 "
                                  f"for any free one") from None
            if exc.errno == errno.EACCES:
                raise ConfigError(f"live port = {port}: not allowed to bind on {host} "
                                  f"(ports below 1024 need privileges)") from None
            if exc.errno == errno.EADDRNOTAVAIL:
                raise ConfigError(f"live host = {host!r}: not an address of this machine "
                                  f"(cannot bind: {exc.strerror})") from None
            raise ConfigError(f"live host = {host!r}, port = {port}: cannot bind "
                              f"({exc.strerror})") from None
        return int(s.getsockname()[1])
