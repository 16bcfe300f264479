"""A run's training sessions as its episodes end: each finished episode logged and counted toward
its session, and each session applied as it starts (its episode length, α's reset when it asks)."""

from __future__ import annotations

import logging

from sacpipe.collection import Collection
from sacpipe.loggers import RunLogger
from sacpipe.records import LossWindow, RunState
from sacpipe.schedule import Schedule
from sacpipe.update import Update

log = logging.getLogger(__name__)  # Hydra's job_logging sends it to the terminal and main.log


class Sessions:
    """The schedule of a run (``schedule``) applied to its collection and update, and its episodes
    recorded in its ``logger`` and ``state``; the objects are the trainer's own (a resume restores
    the schedule and the state in place)."""

    def __init__(
        self,
        schedule: Schedule,
        collection: Collection,
        updater: Update,
        logger: RunLogger,
        state: RunState,
        losses: LossWindow,
    ) -> None:
        self.schedule, self.collection, self.updater = schedule, collection, updater
        self.logger, self.state, self.losses = logger, state, losses

    def record(self, episodes: list[list]) -> float | None:
        """Log each ``[return, length]`` of :func:`~sacpipe.data.ended_episodes`, advance the
        schedule (starting the next session where one ends); return the last return."""
        if not episodes:
            return None
        schedule, state = self.schedule, self.state
        alpha = self.updater.loss.log_alpha.detach().exp().item()
        entropy = self.losses.entropy()
        for ret, length in episodes:
            if schedule.finished:
                break
            state.episodes += 1
            self.logger.log(
                {
                    "episode/index": state.episodes,
                    "episode/session": schedule.index,
                    "episode/return": ret,
                    "episode/length": length,
                    "episode/reward_per_step": ret / max(length, 1),
                    "episode/alpha": alpha,
                    "episode/entropy": entropy,  # the policy's, on the last update's batch
                },
                state.env_steps,
            )
            if schedule.end_episode() and not schedule.finished:
                self.start()
        return episodes[-1][0]

    def start(self, *, resumed: bool = False) -> None:
        """Apply the current session: its episode length, and the loss's session reset if asked
        (α back to its start; not when a run resumes inside the session: α then goes on)."""
        schedule = self.schedule
        session = schedule.current
        self.collection.set_episode_length(session.episode_length)
        if session.reset_alpha and not resumed:
            self.updater.reset_session()
        if len(schedule.sessions) > 1:  # a run of one session has nothing to announce
            count = f"{session.episodes} episodes" if session.episodes is not None else "episodes"
            until = "" if session.episodes is not None else " until total_steps"
            how = "continued" if resumed else "starts"
            alpha = ", α reset to alpha.init" if session.reset_alpha and not resumed else ""
            log.info(
                f"session {schedule.index + 1}/{len(schedule.sessions)} {how} at env step "
                f"{self.state.env_steps}: {count} of {session.episode_length} steps{until}{alpha}"
            )
