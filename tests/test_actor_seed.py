"""Compose actors: id and seed from the replica index and COLLOIDNAV_RUN_SEED."""

from __future__ import annotations

import logging
import socket
import struct
import threading

import pytest

from colloidnav.services.actor import seeding
from colloidnav.services.actor.seeding import compose_identity, replica_index, replica_seed


@pytest.mark.parametrize(("name", "index"), [
    ("colloidnav-actor-1.colloidnav_default", 1),   # compose v2, reverse DNS with network
    ("colloidnav-actor-3", 3),
    ("colloidnav_actor_12", 12),                     # compose v1 names
    ("colloidnav_actor_2.colloidnav_default.", 2),   # a trailing dot of a FQDN
    ("my-project-actor-7.my-project_default", 7),    # a project name with dashes
    ("COLLOIDNAV-ACTOR-4.colloidnav_default", 4),
    ("actor-5", 5),
])
def test_replica_index_of_compose_names(name: str, index: int) -> None:
    assert replica_index(name) == index


@pytest.mark.parametrize("name", [
    None, "", "3f2a9c1b7d4e",                       # a bare container id (the hostname)
    "colloidnav-learner-1.colloidnav_default",     # another service
    "colloidnav-actor.colloidnav_default",         # no number
    "colloidnav-actor-0",                           # compose counts from 1
    "colloidnav-reactor-2",                        # not the actor service
    "colloidnav-actor-2x",
    "colloidnav_default.colloidnav-actor-2",       # the number is not in the host label
    "172.18.0.5",
])
def test_other_names_have_no_index(name: str | None) -> None:
    assert replica_index(name) is None


def test_seed_from_run_seed_and_index() -> None:
    assert replica_seed(0, 1) == 1
    assert replica_seed(0, 2) == 2
    assert replica_seed(3, 2) == 3 * 10007 + 2
    seeds = {replica_seed(r, i) for r in range(5) for i in range(1, 50)}
    assert len(seeds) == 5 * 49  # distinct across run seeds and replicas


def test_identity_from_the_container_name() -> None:
    env = {"COLLOIDNAV_RUN_SEED": "7"}
    assert compose_identity(env, lambda: "colloidnav-actor-2.colloidnav_default") == (
        2, 7 * 10007 + 2)
    assert compose_identity(env, lambda: "colloidnav_actor_1") == (1, 7 * 10007 + 1)


def test_no_run_seed_no_lookup() -> None:
    def boom() -> str:
        raise AssertionError("looked up without a run seed")

    assert compose_identity({}, boom) is None
    assert compose_identity({"COLLOIDNAV_RUN_SEED": " "}, boom) is None


@pytest.mark.parametrize(("env", "lookup"), [
    ({"COLLOIDNAV_RUN_SEED": "0"}, lambda: "3f2a9c1b7d4e"),
    ({"COLLOIDNAV_RUN_SEED": "x"}, lambda: "colloidnav-actor-1"),
    ({"COLLOIDNAV_RUN_SEED": "0"}, lambda: (_ for _ in ()).throw(socket.herror(1, "unknown"))),
    ({"COLLOIDNAV_RUN_SEED": "0"}, lambda: (_ for _ in ()).throw(socket.gaierror(-2, "no"))),
])
def test_failure_falls_back_with_one_warning(env, lookup, caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="colloidnav.actor"):
        assert compose_identity(env, lookup) is None
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "COLLOIDNAV_RUN_SEED" in warnings[0].getMessage()


def test_real_lookup_never_raises(monkeypatch) -> None:
    """Outside compose the reverse lookup gives some name (or fails): no exception."""
    result = compose_identity({"COLLOIDNAV_RUN_SEED": "0"})
    assert result is None or (isinstance(result, tuple) and result[0] >= 1)

    def down(_name: str) -> str:
        raise OSError("resolver down")

    monkeypatch.setattr(seeding.socket, "gethostbyname", down)
    assert compose_identity({"COLLOIDNAV_RUN_SEED": "0"}) is None


def test_compose_sets_the_run_seed_on_actors_only() -> None:
    from pathlib import Path

    yaml = pytest.importorskip("yaml")
    compose = yaml.safe_load((Path(__file__).resolve().parents[1] / "docker-compose.yml")
                             .read_text())
    env = compose["services"]["actor"]["environment"]
    assert env["COLLOIDNAV_RUN_SEED"] == "${COLLOIDNAV_RUN_SEED:-0}"
    for name in ("replay", "learner", "evaluator"):
        assert "COLLOIDNAV_RUN_SEED" not in compose["services"][name]["environment"]


def encode(name: str) -> bytes:
    return b"".join(bytes([len(x)]) + x.encode() for x in name.split(".")) + b"\0"


def ptr_answer(query: bytes, name: str, rcode: int = 0) -> bytes:
    """A DNS server's answer to a PTR query: the question echoed, one compressed answer."""
    qid = struct.unpack(">H", query[:2])[0]
    question = query[12:]
    rdata = encode(name)
    answer = (b"\xc0\x0c" + struct.pack(">HHIH", 12, 1, 600, len(rdata)) + rdata
              if rcode == 0 else b"")
    header = struct.pack(">HHHHHH", qid, 0x8180 | rcode, 1, 1 if rcode == 0 else 0, 0, 0)
    return header + question + answer


def test_ptr_query_and_answer_round_trip() -> None:
    query = seeding.ptr_query("172.18.0.5", 0x1234)
    assert encode("5.0.18.172.in-addr.arpa") in query
    name = "colloidnav-actor-2.colloidnav_default"
    assert seeding.parse_ptr_response(ptr_answer(query, name), 0x1234) == name
    assert seeding.parse_ptr_response(ptr_answer(query, name), 0x4321) is None  # another id
    assert seeding.parse_ptr_response(ptr_answer(query, name, rcode=3), 0x1234) is None
    assert seeding.parse_ptr_response(b"\x12\x34", 0x1234) is None


def test_nameservers_of_resolv_conf() -> None:
    text = "# Docker\nnameserver 127.0.0.11\nsearch x\noptions ndots:0\nnameserver 10.0.0.2\n"
    assert seeding.nameservers(text) == ["127.0.0.11", "10.0.0.2"]


def test_reverse_dns_asks_the_server() -> None:
    """A DNS server on loopback answers as Docker's embedded one does."""
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    port = server.getsockname()[1]
    asked: list[bytes] = []

    def serve() -> None:
        query, addr = server.recvfrom(512)
        asked.append(query)
        server.sendto(ptr_answer(query, "colloidnav-actor-3.colloidnav_default"), addr)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        name = seeding.reverse_dns("172.18.0.7", ["127.0.0.1"], port=port, timeout=5)
    finally:
        thread.join(5)
        server.close()
    assert name == "colloidnav-actor-3.colloidnav_default"
    assert encode("7.0.18.172.in-addr.arpa") in asked[0]
    assert replica_index(name) == 3


def test_reverse_dns_without_an_answer_is_none() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))  # receives, never answers
        port = silent.getsockname()[1]
        assert seeding.reverse_dns("172.18.0.7", ["127.0.0.1"], port=port, timeout=0.2) is None
    assert seeding.reverse_dns("172.18.0.7", [], timeout=0.2) is None
