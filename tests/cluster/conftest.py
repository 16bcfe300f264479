"""The cluster tier runs only when asked for by its marker (``pytest -n 0 -m cluster tests/cluster``):
each test holds the machine for minutes, and its time limits assume the cores are its own."""

from __future__ import annotations

import pytest


def pytest_collection_modifyitems(config, items):
    if "cluster" in (config.option.markexpr or ""):
        return
    skip = pytest.mark.skip(reason="the cluster tier: run it with -m cluster")
    for item in items:
        if item.get_closest_marker("cluster"):
            item.add_marker(skip)
