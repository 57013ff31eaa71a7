"""`colloidnav bench replay --keys`: plain, the shared actor key and an actor's own key, side
by side, on a copy of the key set (the user's is left as it was)."""

from __future__ import annotations

import pytest

from colloidnav.common.wire.keys import make_key_set
from colloidnav.services.bench import replay as bench_replay


@pytest.mark.slow
def test_the_per_actor_key_is_measured_beside_the_shared_one(tmp_path, monkeypatch,
                                                             capsys) -> None:
    keys = tmp_path / "keys"
    make_key_set(keys)
    before = sorted(p.relative_to(keys) for p in keys.rglob("*"))
    monkeypatch.setattr(bench_replay, "ROUNDS", 1)  # one round of each: the plumbing
    result = bench_replay.compare_with_keys("off", keys, seconds=1.0)
    for label in ("curve", "curve_own_key"):
        assert result[label]["inserts_per_s"] > 0 and result[label]["samples_per_s"] > 0
        assert 0 < result[label]["inserts_ratio"] < 10
    assert "own key" in capsys.readouterr().out
    assert sorted(p.relative_to(keys) for p in keys.rglob("*")) == before
