"""Where the project's servers listen: this machine only (loopback) unless the user says otherwise,
and a one-line warning on stderr when the user says otherwise.

Every server of the project binds to :data:`LOOPBACK` by default: the web viewer (``view --web``,
``--rerun web``: its page on :data:`DEFAULT_WEB_PORT`, its data on the next port), the rig emulator
(``rig emulate``), and the local dask cluster of ``sweep`` / ``reproduce`` (its scheduler, nannies and
workers, always). :func:`is_loopback` is the one rule for "only this machine can reach it", and
:func:`exposure_warning` the one line a server given another address prints. Standard library only,
so that ``dsa-mj --help`` stays cheap.
"""

from __future__ import annotations

import ipaddress
import socket

LOOPBACK = "127.0.0.1"  #: where every server binds unless told otherwise: this machine only
DEFAULT_WEB_PORT = 9090  #: a web viewer's page port (rerun's default; its data on the next port)
DEFAULT_WEB_HOST = LOOPBACK  #: a web viewer binds to this machine only unless told otherwise


def _ip_is_loopback(text: str) -> bool:
    ip = ipaddress.ip_address(text.split("%", 1)[0])  # (an IPv6 zone: fe80::1%eth0)
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped  # ::ffff:127.0.0.1
    return ip.is_loopback


def is_loopback(host: str) -> bool:
    """Whether a server bound to ``host`` (an IP address, ``[v6]``, or a name) is reachable from this
    machine only: a loopback address (127.0.0.0/8, ::1), or a name every address of which is one
    (``localhost``). The wildcard (0.0.0.0, ::, "") and a name that does not resolve are not."""
    host = host.strip().strip("[]")
    if not host:
        return False
    try:
        return _ip_is_loopback(host)
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (OSError, UnicodeError):
        return False
    return bool(infos) and all(_ip_is_loopback(str(info[4][0])) for info in infos)


def exposure_warning(host: str, ports: tuple[int, ...], reach: str) -> str | None:
    """The one line to print (on stderr, after the command's name) when a server listens on ``host``
    beyond this machine, or None on the loopback. ``reach``: what a stranger gets, e.g. "sees the
    run", "can reach the rig"."""
    if is_loopback(host):
        return None
    where = f"[{host}]" if ":" in host else host
    if len(ports) == 1:
        place, them = f"{where}:{ports[0]}", "that port"
    else:
        place, them = f"{where} ports {' and '.join(map(str, ports))}", "them"
    return f"warning: listening on {place}, beyond this machine: anyone who can reach {them} {reach}"
