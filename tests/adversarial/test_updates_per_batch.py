"""Updates follow the frames actually collected, and no collector runs past ``total_steps``.

``collector.frames_per_batch`` larger than one: every batch gets ``updates_per_step`` updates per
env step it holds, the short last batch too, and a batch larger than the whole run is cut to it.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from ..conftest import TINY, train_inprocess

RUN = ["env=inverted_pendulum", *TINY, "total_steps=240", "optim.updates_per_step=2"]


@pytest.mark.parametrize("kind", ["lean", "torchrl"])
@pytest.mark.parametrize("frames_per_batch", [100, 1000])
def test_updates_follow_the_frames_collected(kind, frames_per_batch, tmp_path: Path):
    # 240 steps: the prefill's, then batches of 100 (the last one short) or one batch cut to what is left.
    summary = train_inprocess(
        tmp_path / "run", [*RUN, f"collector.kind={kind}", f"collector.frames_per_batch={frames_per_batch}"]
    )
    trained = 240 - summary["prefill_steps"]
    assert summary["status"] == "completed" and summary["env_steps"] == 240
    assert summary["updates"] == 2 * trained  # the buffer holds a minibatch after the prefill
