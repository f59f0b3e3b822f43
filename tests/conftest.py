"""Shared test configuration: vcan tests run only where a SocketCAN vcan0 exists; Ctrl-C
works in the tests' processes even when the run was started in the background."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest


@pytest.fixture(autouse=True, scope="session")
def _sigint_default():
    """A test run started in the background by a non-interactive shell (``cmd &``) inherits
    SIGINT ignored, and so would every process the tests start: the tests that interrupt a
    run (``hil rig``, ``can.logger``, the recorder) need it. Python's default for the session."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        yield
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    else:
        yield


def has_vcan0() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def pytest_collection_modifyitems(config, items):
    if has_vcan0():
        return
    skip = pytest.mark.skip(reason="no SocketCAN vcan0 here (see ../shared/vcanvm/README.md)")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)
