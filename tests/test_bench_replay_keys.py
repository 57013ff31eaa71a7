"""`colloidnav bench replay --keys`: plain, the shared actor key and an actor's own key, side
by side, on a copy of the key set (the user's is left as it was)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from colloidnav.common.wire.keys import make_key_set


@pytest.mark.slow
def test_the_per_actor_key_is_measured_beside_the_shared_one(tmp_path) -> None:
    keys = tmp_path / "keys"
    make_key_set(keys)
    before = sorted(p.relative_to(keys) for p in keys.rglob("*"))
    done = subprocess.run([sys.executable, "-m", "colloidnav", "bench", "replay", "--keys",
                           str(keys), "--seconds", "1", "--wal", "off", "--json"],
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    for label in ("curve", "curve_own_key"):
        assert result[label]["inserts_per_s"] > 0 and result[label]["samples_per_s"] > 0
        assert 0 < result[label]["inserts_ratio"] < 10
    assert "own key" in done.stdout
    assert sorted(p.relative_to(keys) for p in keys.rglob("*")) == before
