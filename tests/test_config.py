import tomllib

import pytest

from colloidnav.common.config import Config, ConfigError, load_config, save_config, to_toml


def test_defaults_round_trip_through_toml(tmp_path):
    path = tmp_path / "config.toml"
    save_config(Config(), path)
    assert load_config(path) == Config()
    # Every field is documented in the printed defaults.
    text = to_toml(Config())
    assert text.count("# ") >= sum(len(v) for v in Config().to_dict().values())
    tomllib.loads(text)


def test_file_env_and_flag_precedence(tmp_path, monkeypatch):
    path = tmp_path / "c.toml"
    path.write_text("[learner]\nlr = 0.01\nbatch_size = 32\n[actor]\nmaps = ['FreeSpace']\n")
    monkeypatch.setenv("COLLOIDNAV_SET", "learner.batch_size=16;replay.prioritized=false")
    config = load_config(path, sets=["learner.lr=0.5"])
    assert config.learner.lr == 0.5
    assert config.learner.batch_size == 16
    assert config.replay.prioritized is False
    assert config.actor.maps == ["FreeSpace"]


def test_list_values_from_flags_with_or_without_brackets():
    plain = load_config(sets=["actor.map_weights=0.5,0.5", "actor.maps=FreeSpace,TrainA"])
    bracketed = load_config(
        sets=["actor.map_weights=[0.5, 0.5]", "actor.maps=['FreeSpace','TrainA']"]
    )
    for config in (plain, bracketed):
        assert config.actor.map_weights == [0.5, 0.5]
        assert config.actor.maps == ["FreeSpace", "TrainA"]


def test_unknown_keys_and_bad_values_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown key learner\.lrr"):
        load_config(sets=["learner.lrr=1"])
    with pytest.raises(ConfigError, match="unknown config section"):
        load_config(sets=["nope.x=1"])
    with pytest.raises(ConfigError, match="cannot use"):
        load_config(sets=["learner.batch_size=many"])
    with pytest.raises(ConfigError, match="list of float"):
        load_config(sets=["actor.map_weights=0.5,lots"])
    bad = tmp_path / "bad.toml"
    bad.write_text("[learner\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_the_value_histogram_network_refuses_shaped_returns():
    with pytest.raises(ConfigError, match=r"cannot be combined with replay\.shaping"):
        load_config(sets=["learner.network=fast-ray-hl", "replay.shaping=0.8"])
    assert load_config(sets=["learner.network=fast-ray-hl"]).learner.network == "fast-ray-hl"


def test_config_files_of_earlier_runs_with_the_actors_n_step_still_load(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text("[actor]\nn_step = 1\ngamma = 0.99\n")
    assert load_config(path) == Config()
    with pytest.raises(ConfigError, match=r"replay\.n_step"):
        load_config(sets=["actor.n_step=3"])


def test_advantage_learning_is_chosen_by_learner_td_target():
    config = load_config(
        sets=["learner.td_target=advantage-learning", "learner.advantage_alpha=0.9"]
    )
    assert (config.learner.td_target, config.learner.advantage_alpha) == ("advantage-learning", 0.9)
    with pytest.raises(ConfigError, match=r"needs learner\.td_target=advantage-learning"):
        load_config(sets=["learner.advantage_alpha=0.9"])
    with pytest.raises(ConfigError, match=r"must be in \(0, 1\)"):
        load_config(sets=["learner.td_target=advantage-learning"])
