"""Shared test configuration: vcan tests run only where a SocketCAN vcan0 exists."""

from __future__ import annotations

from pathlib import Path

import pytest


def has_vcan0() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def pytest_collection_modifyitems(config, items):
    if has_vcan0():
        return
    skip = pytest.mark.skip(reason="no SocketCAN vcan0 here (see ../shared/vcanvm/README.md)")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)
