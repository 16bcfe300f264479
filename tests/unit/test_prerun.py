"""The pre-run checks say what a valid config will do that its user may not expect."""

from __future__ import annotations

import pytest

from sacpipe import prerun

from ..conftest import compose_config


@pytest.mark.parametrize("resumed", [False, True])
def test_a_run_that_trains_nothing_is_said_to_before_the_prefill(resumed: bool):
    lines = prerun.before_prefill(compose_config(["optim.updates_per_step=0"]), prefilling=True, resumed=resumed)
    said = [line for line in lines if line.startswith("optim.updates_per_step=0")]
    assert said == (
        []
        if resumed
        else ["optim.updates_per_step=0: the run collects env steps and trains nothing (a collect-only run)"]
    )
    assert not prerun.before_prefill(compose_config([]), prefilling=True, resumed=False)  # the defaults: nothing to say
