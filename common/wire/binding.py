"""Where a service may listen: loopback unless keys (ZeroMQ; metrics: HTTPS with client
certificates) or an explicit opt-in (metrics, plain HTTP) allow another address, and the flags
that say so."""

from __future__ import annotations

import argparse
import ipaddress
from pathlib import Path

from colloidnav.common.cliutil import UsageError


def bind_host(address: str) -> str | None:
    """The host of a ZeroMQ endpoint (None for ipc:// and inproc://), or a bare host."""
    scheme, sep, rest = address.partition("://")
    if not sep:
        return address.strip("[]")
    if scheme not in ("tcp", "ws", "wss"):
        return None
    return rest.rsplit(":", 1)[0].strip("[]")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_metrics_bind(args: argparse.Namespace) -> None:
    """UsageError for a metrics endpoint off loopback that is plain HTTP (no --metrics-tls)
    without --metrics-public (or --insecure): --keys protects ZeroMQ, not HTTP."""
    host = bind_host(args.metrics_addr)
    if getattr(args, "metrics_tls", None) is not None:
        return  # HTTPS, admitting only clients with the key set's client certificate
    if args.metrics_public or args.insecure or host is None or is_loopback(host):
        return
    raise UsageError(f"refusing to serve metrics on {args.metrics_addr} (plain HTTP: --keys "
                     "does not protect it): pass --metrics-tls DIR (HTTPS with client "
                     "certificates, from `colloidnav keys`), --metrics-public on a network you "
                     "trust, or bind 127.0.0.1")


def check_bind(address: str, *, keys: bool, insecure: bool, what: str) -> None:
    """UsageError for binding a non-loopback address without keys (unless insecure)."""
    host = bind_host(address)
    if keys or insecure or host is None or is_loopback(host):
        return
    raise UsageError(f"refusing to bind {what} to {address} without --keys (anyone who reaches "
                     "it would be served): give --keys DIR from `colloidnav keys`, bind "
                     "127.0.0.1, or pass --insecure on a network you trust")


def add_key_arguments(parser: argparse.ArgumentParser) -> None:
    """--keys, --insecure, --metrics-addr, --metrics-tls and --metrics-public, shared by the
    four services."""
    add = parser.add_argument
    add("--keys", type=Path, default=None, metavar="DIR",
      help="key set from `colloidnav keys`: talk CURVE-encrypted, to and from known keys "
           "only (this process reads only the files it needs)")
    add("--insecure", action="store_true",
      help="allow binding a non-loopback address without --keys (a network you trust)")
    add("--metrics-addr", default="127.0.0.1",
      help="address the Prometheus endpoint binds (0.0.0.0: every interface; another than "
           "loopback needs --metrics-tls or --metrics-public)")
    add("--metrics-tls", type=Path, default=None, metavar="DIR",
      help="serve metrics over HTTPS, only to clients with the key set's client certificate "
           "(Prometheus): DIR holds ca.crt, server.crt and server.key (a key set's metrics/ "
           "folder, from `colloidnav keys`); allowed on any address")
    add("--metrics-public", action="store_true",
      help="allow plain-HTTP metrics on an address other than loopback (CURVE keys do not "
           "protect HTTP), so only on a network you trust; --metrics-tls needs no such flag")
