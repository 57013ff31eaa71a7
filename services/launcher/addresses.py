"""Where `colloidnav train` binds its replay and weight broadcast, where its own children
connect, and the address it tells other machines to join (`--host`, `--replay-port`,
`--learner-port`)."""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import dataclass

from colloidnav.common.cliutil import UsageError, free_port

LOOPBACK = "127.0.0.1"
ANY = "0.0.0.0"


def outward_address() -> str:
    """This host's address on its default route (a UDP socket's source address: nothing is
    sent), or loopback where there is no route."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: routed, never answered
            return str(s.getsockname()[0])
        except OSError:
            return LOOPBACK


def check_host(host: str) -> str:
    try:
        return str(ipaddress.IPv4Address(host))
    except ValueError:
        raise UsageError(f"--host must be an IPv4 address of this machine (or {ANY}), "
                         f"not {host!r}") from None


@dataclass(frozen=True)
class ServiceAddresses:
    """ZeroMQ endpoints of the replay (`replay_*`) and the weight broadcast (`weights_*`):
    `bind` for the servers, `local` for this launcher's children, `reach` for other hosts
    (the join command and run.json)."""

    host: str
    reach_host: str
    replay_port: int
    weights_port: int

    @classmethod
    def choose(cls, host: str = LOOPBACK, replay_port: int = 0, weights_port: int = 0,
               ) -> ServiceAddresses:
        host = check_host(host)
        for name, port in (("--replay-port", replay_port), ("--learner-port", weights_port)):
            if not 0 <= port <= 65535:
                raise UsageError(f"{name} must be a TCP port (1-65535, or 0: a free one)")
        if replay_port and replay_port == weights_port:
            raise UsageError("--replay-port and --learner-port must differ")
        probe = LOOPBACK if host == ANY else host  # where free ports are looked for
        try:
            replay_port = replay_port or free_port(probe)
            weights_port = weights_port or free_port(probe)
        except OSError as e:
            raise UsageError(f"cannot bind {host}: {e.strerror or e} (is it an address of "
                             "this machine?)") from None
        reach = outward_address() if host == ANY else host
        return cls(host, reach, replay_port, weights_port)

    @property
    def local_host(self) -> str:
        """Where this launcher's own children connect (loopback when binding every interface)."""
        return LOOPBACK if self.host == ANY else self.host

    def _endpoints(self, host: str) -> tuple[str, str]:
        return f"tcp://{host}:{self.replay_port}", f"tcp://{host}:{self.weights_port}"

    @property
    def replay_bind(self) -> str:
        return self._endpoints(self.host)[0]

    @property
    def weights_bind(self) -> str:
        return self._endpoints(self.host)[1]

    @property
    def replay_local(self) -> str:
        return self._endpoints(self.local_host)[0]

    @property
    def weights_local(self) -> str:
        return self._endpoints(self.local_host)[1]

    @property
    def replay_reach(self) -> str:
        return self._endpoints(self.reach_host)[0]

    @property
    def weights_reach(self) -> str:
        return self._endpoints(self.reach_host)[1]
