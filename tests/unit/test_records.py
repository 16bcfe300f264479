"""The lines a run logs as it goes (sacpipe.records)."""

from __future__ import annotations

from sacpipe.records import RunState, eval_line


def test_the_time_left_trains_at_this_process_rate_once_it_has_trained():
    """A run resumed at 100k env steps had trained until then in 4,000 s (25 env steps/s); this
    process trains 50k steps in 500 s (100 steps/s). Evaluations took 500 s over the 150k steps.
    400k steps are left: 4,000 s of training at this process's rate and 1,333 s of evaluation at
    the run's, 1:28:53, not the 13,333 s (3:42:13) of the whole run's rate. The env steps/s said
    are the whole run's, as its summary counts them; before this process has trained, the time
    left is at that rate."""
    state = RunState(env_steps=150_000, prefill_steps=0, timers={"train": 4_500.0, "eval": 500.0, "prefill": 0.0})
    line = eval_line(state, 550_000, 1.0, 0.0, 0.1, since=(100_000, 4_000.0))
    assert line.endswith(", 33 env steps/s, 1:28:53 left"), line
    assert eval_line(state, 550_000, 1.0, 0.0, 0.1).endswith(", 33 env steps/s, 3:42:13 left")
    assert eval_line(state, 550_000, 1.0, 0.0, 0.1, since=(150_000, 4_500.0)).endswith("3:42:13 left")
