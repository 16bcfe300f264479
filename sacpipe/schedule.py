"""Training sessions (the study's sec. 4.2-4.3): the same agent and replay buffer trained in
sessions of different episode lengths, α optionally reset to ``alpha.init`` as each one starts.

The schedule only counts; the trainer applies a session by setting the collector env's
``StepCounter.max_steps`` (the episode length) and resetting α. A switch takes effect from the
next collector batch, so with ``collector.frames_per_batch=1`` (the default) exactly at an
episode boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

from sacpipe.config import ScheduleConfig


@dataclass(frozen=True)
class Session:
    episodes: int | None  # None: until the run's total_steps
    episode_length: int
    reset_alpha: bool


class Schedule:
    """Where the run is in its list of sessions.

    Args:
        cfg: the ``schedule`` config node.
        default_length: the episode length of a session that sets none (the env's).
    """

    def __init__(self, cfg: ScheduleConfig, default_length: int) -> None:
        self.sessions = [
            Session(s.episodes, s.max_episode_steps or default_length, s.reset_alpha) for s in cfg.sessions
        ]
        self.index = 0  # the current session
        self.episodes_done = 0  # episodes finished in the current session

    @property
    def finished(self) -> bool:
        return self.index >= len(self.sessions)

    @property
    def current(self) -> Session:
        return self.sessions[self.index]

    @property
    def longest_episode(self) -> int:
        return max(s.episode_length for s in self.sessions)

    def first_cut(self, steps: int) -> int | None:
        """The index of the first session that ``steps`` env steps of full-length episodes cannot
        finish (or, for an open last session, start); None when they finish every counted one."""
        for i, session in enumerate(self.sessions):
            if session.episodes is None:
                return i if steps <= 0 else None
            steps -= session.episodes * session.episode_length
            if steps < 0:
                return i
        return None

    def steps_to(self, index: int) -> int:
        """The env steps of full-length episodes that the sessions before ``index`` take."""
        return sum(s.episodes * s.episode_length for s in self.sessions[:index])

    def end_episode(self) -> bool:
        """Count a finished episode; True when it completes the current session."""
        self.episodes_done += 1
        if self.current.episodes is not None and self.episodes_done >= self.current.episodes:
            self.index += 1
            self.episodes_done = 0
            return True
        return False

    def state_dict(self) -> dict:
        return {"index": self.index, "episodes_done": self.episodes_done}

    def load_state_dict(self, state: dict) -> None:
        self.index, self.episodes_done = int(state["index"]), int(state["episodes_done"])


def inline_name(cfg: ScheduleConfig) -> str:
    """The name of sessions given on the command line (``schedule.sessions=[...]``), which keep
    their group option's name otherwise: what they are, e.g. ``custom 3 x 20 α-reset, rest x env``."""
    parts = []
    for s in cfg.sessions:
        count = "rest" if s.episodes is None else str(s.episodes)
        length = "env" if s.max_episode_steps is None else str(s.max_episode_steps)
        parts.append(f"{count} x {length}" + (" α-reset" if s.reset_alpha else ""))
    return "custom " + ", ".join(parts)
