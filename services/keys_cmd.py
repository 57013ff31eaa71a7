"""`colloidnav keys --out DIR`: a fresh key set for the replay server, the learner's weight
broadcast and the three client roles (common.wire.keys describes the files), and the
certificates of the metrics endpoints and of Prometheus (common.wire.metrics_certs).

`--actors N` also makes N actor keys of their own, `actor-1` ... `actor-N`, in DIR/actors/
(`NAME.key`, `NAME.key_secret`); an actor uses one with `--keys DIR --key-name NAME`.
`colloidnav keys add-actor NAME --out DIR` adds one to an existing set (NAME: letters,
digits, - and _; never a name in use or once revoked); `colloidnav keys revoke NAME --out
DIR` moves its pair to DIR/revoked/, and the running replay and weight broadcast refuse it
within seconds, without a restart. `colloidnav keys metrics --out DIR` adds the metrics
certificates to a key set made without them (`--force`: new ones in place of the old).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from colloidnav.common.cliutil import UsageError
from colloidnav.common.wire.keys import (
    ACTORS_DIR,
    NEEDS,
    REVOKED_DIR,
    add_actor_key,
    make_key_set,
    revoke_actor_key,
)
from colloidnav.common.wire.metrics_certs import (
    CA_KEY,
    CLIENT_FILES,
    METRICS_DIR,
    SERVER_FILES,
    make_metrics_certs,
)

ACTIONS = ("add-actor", "revoke", "metrics")


def owner(value: str) -> tuple[int, int]:
    """`UID:GID` (argparse type)."""
    uid, _, gid = value.partition(":")
    try:
        return int(uid), int(gid or uid)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not UID:GID: {value!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", nargs="?", default=None, metavar="ACTION",
                        help="add-actor NAME: one more actor key in DIR's set; revoke NAME: "
                             "refuse that actor's key from now on; metrics: the metrics "
                             "certificates for DIR's set (none: make a key set)")
    parser.add_argument("name", nargs="?", default=None, metavar="NAME",
                        help="the actor key's name (letters, digits, - and _)")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder for the key set (made if missing)")
    parser.add_argument("--force", action="store_true",
                        help="replace a key set already in DIR")
    parser.add_argument("--actors", type=int, default=0, metavar="N",
                        help="also make N actor keys of their own, actor-1 ... actor-N, in "
                             f"DIR/{ACTORS_DIR}/")
    parser.add_argument("--owner", type=owner, default=None, metavar="UID:GID",
                        help="give the files to this user (as root; e.g. 1000:1000, the "
                             "image's user, for compose secrets)")


def run(args: argparse.Namespace) -> int:
    if args.action is None:
        return make(args)
    if args.action not in ACTIONS:
        raise UsageError(f"unknown action {args.action!r}: add-actor NAME, revoke NAME, "
                         "metrics, or none to make a key set")
    if args.action == "metrics":
        if args.name is not None or args.actors:
            raise UsageError("metrics takes neither a NAME nor --actors")
        if not (args.out / "actor.key").exists():
            raise UsageError(f"{args.out} holds no key set (make one with "
                             "`colloidnav keys --out DIR`)")
        make_metrics_certs(args.out, force=args.force, owner=args.owner)
        print_metrics(args.out)
        return 0
    if args.name is None:
        raise UsageError(f"{args.action} needs the actor key's NAME")
    if args.actors or args.force:
        raise UsageError(f"{args.action} takes neither --actors nor --force")
    if args.action == "add-actor":
        add_actor_key(args.out, args.name, owner=args.owner)
        print(f"actor key {args.name} in {args.out}/{ACTORS_DIR}/ ({args.name}.key_secret "
              "is private, mode 0600)")
        print(f"its actor reads {ACTORS_DIR}/{args.name}.key_secret replay-server.key "
              f"weights-server.key (--keys DIR --key-name {args.name})")
        return 0
    moved = revoke_actor_key(args.out, args.name)
    print(f"actor key {args.name} revoked: moved to {moved.parent}/ ({REVOKED_DIR}); running "
          "servers refuse it within seconds")
    return 0


def print_metrics(out: Path) -> None:
    print(f"metrics certificates in {out}/{METRICS_DIR}/ (*.key are private; the CA's key, "
          f"{CA_KEY}, only issues certificates: no process reads it)")
    print(f"  {'endpoints':<10} {' '.join(SERVER_FILES)} (--metrics-tls {out}/{METRICS_DIR})")
    print(f"  {'Prometheus':<10} {' '.join(CLIENT_FILES)} (tls_config: colloidnav "
          f"prometheus-config --metrics-tls {out}/{METRICS_DIR})")


def make(args: argparse.Namespace) -> int:
    made = make_key_set(args.out, force=args.force, owner=args.owner, actors=args.actors)
    made += make_metrics_certs(args.out, force=True, owner=args.owner)  # a new set: new CA
    print(f"key set in {args.out} ({len(made)} files; *.key_secret are private, mode 0600)")
    print("each process reads (--keys DIR or COLLOIDNAV_KEYS):")
    for process, files in NEEDS.items():
        print(f"  {process:<10} {' '.join(files)}")
    if args.actors:
        print(f"  {'actor-N':<10} {ACTORS_DIR}/actor-N.key_secret replay-server.key "
              f"weights-server.key (--key-name actor-N); replay and learner: {ACTORS_DIR}/")
    print("train: all of them; an actor on another machine: the actor's three")
    print_metrics(args.out)
    return 0
