"""`colloidnav keys --out DIR`: a fresh key set for the replay server, the learner's weight
broadcast and the three client roles (common.wire.keys describes the files)."""

from __future__ import annotations

import argparse
from pathlib import Path

from colloidnav.common.wire.keys import NEEDS, make_key_set


def owner(value: str) -> tuple[int, int]:
    """`UID:GID` (argparse type)."""
    uid, _, gid = value.partition(":")
    try:
        return int(uid), int(gid or uid)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not UID:GID: {value!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder for the key set (made if missing)")
    parser.add_argument("--force", action="store_true",
                        help="replace a key set already in DIR")
    parser.add_argument("--owner", type=owner, default=None, metavar="UID:GID",
                        help="give the files to this user (as root; e.g. 1000:1000, the "
                             "image's user, for compose secrets)")


def run(args: argparse.Namespace) -> int:
    made = make_key_set(args.out, force=args.force, owner=args.owner)
    print(f"key set in {args.out} ({len(made)} files; *.key_secret are private, mode 0600)")
    print("each process reads (--keys DIR or COLLOIDNAV_KEYS):")
    for process, files in NEEDS.items():
        print(f"  {process:<10} {' '.join(files)}")
    print("train: all of them; an actor on another machine: the actor's three")
    return 0
