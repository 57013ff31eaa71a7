import subprocess
import sys

from conftest import cli


def test_help_lists_subcommands():
    out = subprocess.run(
        [sys.executable, "-m", "colloidnav", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "train" in out and "bench" in out


def test_bench_learner_names_the_networks_when_asked_for_an_unknown_one():
    done = subprocess.run(
        [sys.executable, "-m", "colloidnav", "bench", "learner", "--also",
         "fast,nope"],
        capture_output=True, text=True,
    )
    assert done.returncode == 2
    assert "unknown network(s) nope" in done.stderr and "goal-overlay" in done.stderr


# --- help, version, flags shared by every service ----------------------------------------------

def subparser(name: str):
    import argparse

    from colloidnav.services.cli import build_parser

    parser = build_parser(name)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def test_version():
    done = cli("--version")
    assert done.returncode == 0 and done.stdout.startswith("colloidnav ")
    assert done.stdout.split()[1][0].isdigit()


def test_every_subcommand_shows_its_defaults():
    from colloidnav.services.cli import SUBCOMMANDS

    for name in SUBCOMMANDS:
        p = subparser(name)
        p.format_help()  # formats without error
        for action in p._actions:
            d = action.default
            if not action.option_strings or d in (None, False, "", []) or action.dest == "help":
                continue
            help_text = p._get_formatter()._expand_help(action) if action.help else ""
            assert "default" in help_text, (name, action.dest, help_text)
    assert "(default: 2)" in cli("train", "--help").stdout  # --actors


def test_bench_help_lists_each_kinds_flags():
    out = cli("bench", "--help").stdout
    for flag in ("--max-actors", "--seeds", "--also", "--rounds", "--network"):
        assert flag in out, flag
    assert "sim: --json and --seconds only" in out
    assert "--kill9" in out and "--keys DIR" in out


def test_every_service_has_log_level_and_log_format():
    for name in ("actor", "learner", "replay", "evaluator", "train"):
        actions = {a.dest: a for a in subparser(name)._actions}
        assert actions["log_level"].choices and "INFO" in actions["log_level"].choices, name
        assert tuple(actions["log_format"].choices) == ("text", "json"), name


def test_log_format_follows_the_environment():
    import os
    from unittest import mock

    for value, expected in (("json", "json"), ("plain", "text"), ("TEXT", "text")):
        with mock.patch.dict(os.environ, {"COLLOIDNAV_LOG_FORMAT": value}):
            for name in ("actor", "train"):
                assert subparser(name).parse_args([]).log_format == expected, (name, value)
    with mock.patch.dict(os.environ, {"COLLOIDNAV_LOG_FORMAT": "json"}):
        assert subparser("replay").parse_args(["--log-format", "text"]).log_format == "text"


def test_learner_and_replay_bind_loopback_by_default():
    def host(endpoint: str) -> str:
        return endpoint.split("://", 1)[1].rsplit(":", 1)[0]

    learner = subparser("learner").parse_args([]).bind
    replay = subparser("replay").parse_args([]).bind
    assert host(learner) == host(replay) == "127.0.0.1"


# --- user errors: one line on stderr, exit status 2 -------------------------------------------

def assert_user_error(done: subprocess.CompletedProcess, *words: str) -> None:
    assert done.returncode == 2, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])


def test_bad_set_value_is_one_line_and_exit_2():
    assert_user_error(cli("config", "--set", "learner.lr=abc"), "learner.lr", "abc")
    assert_user_error(cli("config", "--set", "learner.nope=1"), "learner.nope")
    assert_user_error(cli("config", "--set", "no-dot"), "no-dot")


def test_unknown_choice_is_one_line_and_exit_2():
    assert_user_error(cli("config", "--set", "learner.network=bogus"), "learner.network")
    assert_user_error(cli("config", "--set", "env.physics=bogus"), "env.physics")


def test_missing_files_are_one_line_and_exit_2(tmp_path):
    assert_user_error(cli("config", "--config", str(tmp_path / "nope.toml")), "nope.toml")
    assert_user_error(cli("evaluator", "--checkpoint", str(tmp_path / "nope.pt")), "nope.pt")
    assert_user_error(cli("status", str(tmp_path / "no-run")), "no-run")
    assert_user_error(cli("plot", str(tmp_path / "no-run")), "no-run")


def test_a_bad_log_format_in_the_environment_is_a_user_error():
    done = cli("config", env={"COLLOIDNAV_LOG_FORMAT": "json"})  # config logs nothing
    assert done.returncode == 0
    done = cli("evaluator", env={"COLLOIDNAV_LOG_FORMAT": "xml"})
    assert_user_error(done, "xml")


def test_evaluate_still_runs_the_report_with_a_note_that_the_name_is_deprecated():
    old, new = cli("evaluate", "--help"), cli("report", "--help")
    assert old.returncode == new.returncode == 0
    assert old.stdout == new.stdout and "--quick" in new.stdout
    assert old.stderr.strip() == (
        "colloidnav: 'colloidnav evaluate' is deprecated in favour of 'colloidnav report'")
    assert "deprecated" not in new.stderr
    assert "report (evaluate)" in cli("--help").stdout
