"""The logging setup every service shares (common.logsetup)."""

import io
import json
import logging
import subprocess
import sys

import pytest

from colloidnav.common.cliutil import UsageError
from colloidnav.common.logsetup import log_format, setup_logging


@pytest.fixture(autouse=True)
def restore_logging():
    yield
    setup_logging("test", "WARNING", "text")


def test_json_lines_carry_service_level_and_message():
    out = io.StringIO()
    setup_logging("actor", "info", "json", stream=out)
    logging.getLogger("colloidnav.actor").info("actor %d up", 3)
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        logging.getLogger("colloidnav.actor").exception("failed")
    first, second = (json.loads(line) for line in out.getvalue().splitlines())
    assert first["service"] == "actor" and first["level"] == "INFO"
    assert first["message"] == "actor 3 up" and first["logger"] == "colloidnav.actor"
    assert first["time"].endswith("Z")
    assert "RuntimeError: boom" in second["exc_info"]


def test_text_lines_and_the_level():
    out = io.StringIO()
    setup_logging("replay", "WARNING", "plain", stream=out)
    logging.getLogger("x").info("hidden")
    logging.getLogger("x").warning("shown")
    (line,) = out.getvalue().splitlines()
    assert line.endswith("replay WARNING shown")


def test_names_of_the_formats():
    assert log_format("plain") == "text" and log_format("JSON") == "json"
    with pytest.raises(UsageError):
        setup_logging("x", "INFO", "xml")
    with pytest.raises(UsageError):
        setup_logging("x", "LOUD", "text")


def test_a_service_logs_json_when_the_environment_says_so():
    import os

    env = {**os.environ, "COLLOIDNAV_LOG_FORMAT": "json"}
    # the replay server runs until stopped: start it, read its first line, stop it
    proc = subprocess.Popen(
        [sys.executable, "-m", "colloidnav", "replay", "--bind", "tcp://127.0.0.1:*",
         "--metrics-port", "-1", "--wal", "off"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
    )
    try:
        line = proc.stderr.readline()
    finally:
        proc.terminate()
        proc.wait(30)
    assert json.loads(line)["service"] == "replay"
