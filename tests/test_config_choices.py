"""Settings that name a choice are checked when the config loads, without importing torch."""

import subprocess
import sys

import pytest

from colloidnav.common.choices import NETWORK_NAMES
from colloidnav.common.config import ConfigError, load_config


def test_network_names_match_the_network_registry():
    from colloidnav.common.agent.network import NETWORKS

    assert sorted(NETWORK_NAMES) == sorted(NETWORKS)


@pytest.mark.parametrize("setting", [
    "learner.network=bogus", "learner.device=gpu",
    "env.physics=bogus",
    "actor.teacher=oracle", "actor.maps=FreeSpace,Nowhere", "evaluator.maps=Moon,Nowhere",
])
def test_an_unknown_choice_is_refused(setting):
    with pytest.raises(ConfigError, match=setting.split("=")[0]):
        load_config(sets=[setting])


@pytest.mark.parametrize("setting", [
    "learner.network=strided", "learner.network=paper", "learner.device=cuda:1",
    "learner.device=auto", "env.physics=low-noise", "actor.teacher=none",
    "actor.maps=Procedural,TrainTraps", "evaluator.maps=LargeTest,PeriodicDense",
])
def test_known_choices_are_accepted_and_kept(setting):
    key, value = setting.split("=")
    section, name = key.split(".")
    got = getattr(getattr(load_config(sets=[setting]), section), name)
    assert (list(got) if isinstance(got, list | tuple) else got) == (
        value.split(",") if "," in value else value)


def test_loading_the_config_does_not_import_torch():
    code = ("import sys; from colloidnav.common.config import load_config; "
            "load_config(sets=['learner.network=fast']); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize("test_map", ["Rectangles", "Reentrant", "Moon", "LargeTest"])
def test_a_held_out_map_is_refused_for_training(test_map):
    with pytest.raises(ConfigError, match="held-out"):
        load_config(sets=[f"actor.maps=FreeSpace,{test_map}", "actor.map_weights=0.5,0.5"])


def test_the_teacher_choices_match_the_teacher_module():
    from colloidnav.common.baselines.teacher import TEACHERS as used
    from colloidnav.common.choices import TEACHERS

    assert TEACHERS == used == ("geodesic", "proxy", "none")
