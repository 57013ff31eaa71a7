"""An actor's heartbeat names where its metrics are served, and the launcher hands that to
Prometheus as a scrape target: the replay keeps only the port, on the address the actor
connected from, so that no actor can point Prometheus at a host of its choosing."""

from __future__ import annotations

import time

import pytest

from colloidnav.common.wire.replay_client import ReplayClient
from colloidnav.services.replay.dispatch import metrics_target
from colloidnav.services.replay.server import ServerConfig, serve_in_thread


@pytest.mark.parametrize(("advertised", "expected"), [
    ("127.0.0.1:9100", "127.0.0.1:9100"),
    ("metrics.example.org:22", "127.0.0.1:22"),  # the port, on the actor's own address
    ("10.0.0.5:9100/admin", ""),
    ("no-port", ""),
    (":9100", ""),
    ("host:0", ""),
    ("host:70000", ""),
    ("", ""),
])
def test_only_the_port_of_an_advertised_address_is_kept(advertised: str, expected: str) -> None:
    assert metrics_target(advertised, "127.0.0.1") == expected


def test_an_ipv6_peer_is_bracketed_and_an_unknown_peer_gives_no_target() -> None:
    assert metrics_target("x:9100", "::1") == "[::1]:9100"
    assert metrics_target("x:9100", "") == ""


def test_a_heartbeat_naming_another_host_is_listed_on_the_actors_own_address() -> None:
    with (serve_in_thread(ServerConfig(bind="tcp://127.0.0.1:*", capacity=100)) as srv,
          ReplayClient(srv.endpoint, timeout_s=10.0) as client):
        client.heartbeat("actor", "7", {}, "victim.example.org:6379")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            actors = client.info().get("actors", [])
            if actors:
                break
            time.sleep(0.05)
        assert [a["metrics_address"] for a in actors] == ["127.0.0.1:6379"]
