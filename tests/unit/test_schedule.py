"""The session schedule's bookkeeping."""

from __future__ import annotations

from sacpipe.config import ScheduleConfig, SessionConfig
from sacpipe.schedule import Schedule


def test_sessions_advance_after_their_episodes():
    cfg = ScheduleConfig(
        name="t",
        sessions=[SessionConfig(episodes=2, max_episode_steps=30), SessionConfig(episodes=1), SessionConfig()],
    )
    schedule = Schedule(cfg, default_length=1000)
    assert [s.episode_length for s in schedule.sessions] == [30, 1000, 1000]
    assert schedule.longest_episode == 1000
    assert [schedule.end_episode() for _ in range(3)] == [False, True, True]
    assert schedule.index == 2 and not schedule.finished
    assert not any(schedule.end_episode() for _ in range(100))  # the open-ended last session
    state = schedule.state_dict()
    other = Schedule(cfg, default_length=1000)
    other.load_state_dict(state)
    assert other.state_dict() == state


def test_schedule_finishes():
    schedule = Schedule(ScheduleConfig(name="t", sessions=[SessionConfig(episodes=1)]), default_length=5)
    assert schedule.end_episode() and schedule.finished


def test_the_first_session_a_budget_cannot_finish():
    cfg = ScheduleConfig(
        name="t", sessions=[SessionConfig(episodes=2, max_episode_steps=30), SessionConfig(episodes=1)]
    )
    schedule = Schedule(cfg, default_length=100)  # 60 + 100 steps of full-length episodes
    assert [schedule.first_cut(steps) for steps in (160, 159, 60, 59, 0)] == [None, 1, 1, 0, 0]
    assert [schedule.steps_to(i) for i in range(3)] == [0, 60, 160]
    open_last = Schedule(ScheduleConfig(name="t", sessions=[SessionConfig(episodes=2), SessionConfig()]), 100)
    assert [open_last.first_cut(steps) for steps in (201, 200, 199)] == [None, 1, 0]  # the open one must start
