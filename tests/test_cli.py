import subprocess
import sys


def test_help_lists_subcommands():
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "train" in out and "bench" in out


def test_bench_learner_names_the_networks_when_asked_for_an_unknown_one():
    done = subprocess.run(
        [sys.executable, "-m", "services.cli", "bench", "learner", "--also",
         "fast-ray-memory,nope"],
        capture_output=True, text=True,
    )
    assert done.returncode == 2
    assert "unknown network(s) nope" in done.stderr and "fast-ray-memory" in done.stderr
