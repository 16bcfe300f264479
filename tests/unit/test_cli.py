"""Command-line helpers: paths with Hydra's syntax characters in resume=/checkpoint=."""

from __future__ import annotations

import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser

from sacpipe.cli import quote_path_overrides


@pytest.mark.parametrize(
    "path",
    [
        "outputs/sweeps/d/t/alpha=fixed,schedule=single/seed0",
        "/abs/experiment=halfcheetah/seed1/checkpoints/checkpoint-000000010000",
        "odd/it's=a\\path,too",
        "ends\\in=a\\",
        "quote\\'after=backslash",
        "1e3",  # a folder named like a number: Hydra read it as 1000.0
        "1_0",
        "plain/path",
        "true",
    ],
)
@pytest.mark.parametrize("key", ["resume", "checkpoint", "+resume"])
def test_paths_reach_hydra_as_they_are(key: str, path: str):
    (arg,) = quote_path_overrides([f"{key}={path}"])
    (override,) = OverridesParser.create().parse_overrides([arg])
    assert override.key_or_group == key.lstrip("+")
    assert override.value() == path


def test_other_arguments_are_left_alone():
    argv = ["prog", "alpha=fixed,auto", "seed=0,1", "resume=null", "checkpoint='already=quoted'", "--multirun"]
    assert quote_path_overrides(argv) == argv


@pytest.mark.parametrize(
    ("cores", "load", "threads"),
    [(2, 0.0, 2), (2, 0.4, 2), (2, 1.2, 1), (2, 7.0, 1), (8, 3.0, 5), (1, 0.0, 1)],
)
def test_auto_threads_leaves_the_busy_cores_alone(cores, load, threads):
    from sacpipe.main import auto_threads

    assert auto_threads(cores, load) == threads


def test_more_threads_than_the_cores_this_process_may_use_are_said(monkeypatch):
    import os

    from sacpipe.main import oversubscribed

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})  # taskset -c 0,1 on any machine
    assert oversubscribed(1) is None and oversubscribed(2) is None
    assert oversubscribed(3).startswith("sacpipe: threads=3 is more torch threads than this process's 2 cores")
