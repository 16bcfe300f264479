"""The pre-run checks: what a valid config will do that its user may not expect, said before it is done.

:mod:`sacpipe.validation` refuses what cannot run; this module warns of what runs but trains less than
asked (a prefill that takes the budget, fewer steps than a batch, a buffer smaller than the prefill, a
schedule that ``total_steps`` cuts short) and says what the prefill took. The trainer logs each line
where it falls due: before the prefill, or as it ends (where its count of env steps is known).
"""

from __future__ import annotations

import logging

from omegaconf import DictConfig

from sacpipe.data import prefill_min_steps
from sacpipe.messages import plural
from sacpipe.records import RunState
from sacpipe.schedule import Schedule


def before_prefill(cfg: DictConfig, *, prefilling: bool, resumed: bool) -> list[str]:
    """Warnings due before the prefill runs (which may take long): the budget it leaves, and the buffer."""
    lines = []
    floor = max(prefill_min_steps(cfg.prefill), cfg.prefill.episodes)
    if prefilling and floor >= cfg.total_steps:
        lines.append(
            f"the prefill ({floor} random env steps at least) takes the whole budget (total_steps="
            f"{cfg.total_steps}): nothing will be trained; give a larger total_steps or a smaller prefill "
            "(prefill.episodes, prefill.min_steps)"
        )
    elif not resumed and cfg.total_steps < cfg.buffer.batch_size:
        lines.append(
            f"total_steps={cfg.total_steps} is fewer than buffer.batch_size={cfg.buffer.batch_size}: the "
            "buffer never holds a batch, nothing will be trained"
        )
    if not resumed and cfg.optim.updates_per_step == 0:
        lines.append("optim.updates_per_step=0: the run collects env steps and trains nothing (a collect-only run)")
    if not resumed and min(floor, cfg.total_steps) > cfg.buffer.size:
        lines.append(
            f"buffer.size={cfg.buffer.size} is smaller than the prefill ({floor} random env steps at least): "
            f"its first steps are overwritten before training starts; give buffer.size={floor} or more, or a "
            "smaller prefill"
        )
    return lines


def after_prefill(cfg: DictConfig, schedule: Schedule, state: RunState) -> list[tuple[int, str]]:
    """``(logging level, line)`` as the prefill ends: what it took of the budget, the sessions that
    ``total_steps`` leaves no room for, and the evaluations that fell inside it."""
    lines = [(logging.INFO, f"prefill: {state.prefill_steps} random env steps in {state.prefill_episodes} episodes")]
    if cfg.total_steps / 2 <= state.prefill_steps < cfg.total_steps:
        share = state.prefill_steps / cfg.total_steps
        lines.append((logging.WARNING, f"the prefill took {share:.0%} of the budget (total_steps={cfg.total_steps})"))
    if state.prefill_steps < cfg.total_steps:
        cut = cut_sessions(schedule, cfg.total_steps, state.prefill_steps)
        if cut is not None:
            lines.append((logging.WARNING, cut))
    skipped = min(state.prefill_steps, cfg.total_steps - 1) // cfg.eval.every
    if skipped:
        lines.append(
            (
                logging.INFO,
                f"{plural(skipped, 'evaluation')} due every {cfg.eval.every} env steps fell inside "
                "the prefill, where nothing has been trained: skipped",
            )
        )
    return lines


def cut_sessions(schedule: Schedule, total: int, prefill_steps: int) -> str | None:
    """The sessions that ``total`` env steps leave no room for, once the prefill is done: a sweep's
    schedule run with a smaller ``total_steps`` would end as "completed" without them. Counted with
    full-length episodes (HalfCheetah's never end early); None when every session fits."""
    count = len(schedule.sessions)
    cut = schedule.first_cut(total - prefill_steps)
    if cut is None or count == 1:
        return None
    starts = prefill_steps + schedule.steps_to(cut)
    unstarted = cut + 1 if starts < total else cut  # the first session that never starts (0-based)
    what = f"session {cut + 1} of {count} would be cut short at env step {total}" if starts < total else ""
    if unstarted < count:
        first, many = unstarted + 1, unstarted + 1 < count
        never = f"sessions {first}-{count}" if many else f"session {first} of {count}"
        never = f"{never} would never start"
        what = f"{what}, and {never}" if what else never
    last_open = schedule.sessions[-1].episodes is None
    needed = prefill_steps + schedule.steps_to(count - 1 if last_open else count) + (1 if last_open else 0)
    return (
        f"total_steps={total} is too few for the schedule: with full-length episodes {what} "
        f"(total_steps={needed} runs every session; fewer are enough where episodes end early)"
    )
