import tomllib

import pytest

from colloidnav.common.config import (
    RETIRED,
    RETIRED_AT,
    Config,
    ConfigError,
    load_config,
    save_config,
    to_toml,
)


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


def test_config_files_of_earlier_runs_with_the_actors_n_step_still_load(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text("[actor]\nn_step = 1\ngamma = 0.99\n")
    assert load_config(path) == Config()
    with pytest.raises(ConfigError, match=r"replay\.n_step"):
        load_config(sets=["actor.n_step=3"])


RETIRED_SETTINGS = [
    "replay.shaping=0.8", "actor.detour_fraction=0.3", "actor.teacher_cone=fixed",
    "learner.td_target=advantage-learning", "learner.advantage_alpha=0.9", "learner.loss=huber",
    "learner.network=fast-ray-memory", "learner.network=fast-ray-hl",
]


@pytest.mark.parametrize("setting", RETIRED_SETTINGS)
def test_a_retired_setting_gets_one_line_naming_the_commit_to_reproduce_it_on(setting):
    with pytest.raises(ConfigError) as error:
        load_config(sets=[setting])
    message = str(error.value)
    assert "\n" not in message and RETIRED_AT in message and setting.split("=")[0] in message


def test_a_config_saved_before_the_options_were_retired_still_loads(tmp_path):
    """A run folder's config.toml from before lists every retired key at its default."""
    path = tmp_path / "config.toml"
    path.write_text(
        "[actor]\nteacher_cone = \"free-space-mdp\"\nteacher_angle = 60.0\n"
        "detour_fraction = 0.0\n[replay]\nshaping = 0.0\nshaping_scale = 25.0\n"
        "shaping_geodesic = true\n[learner]\ntd_target = \"double-dqn\"\nloss = \"mse\"\n"
        "advantage_alpha = 0.0\n"
    )
    assert load_config(path) == Config()


def test_colloidnav_config_lists_no_retired_key():
    text = to_toml(Config())
    for section, key in RETIRED:
        assert f"\n{key} = " not in text.split(f"[{section}]")[1].split("\n[")[0]


def test_the_networks_earlier_names_still_load_as_todays() -> None:
    """Config files and checkpoints of runs before the networks were renamed."""
    assert load_config(sets=["learner.network=fast-ray"]).learner.network == "goal-overlay"
    assert load_config(sets=["learner.network=fast"]).learner.network == "strided"
