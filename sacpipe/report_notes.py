"""What a sweep's report says of the runs it rests on: the returns it reads (and the ones it leaves
out, NaN or unrecorded), the settings it cannot compare (other envs, other episode lengths, unlike
budgets), and the env steps no run reached."""

from __future__ import annotations

import math
import re
from pathlib import Path

import gymnasium as gym

from sacpipe.runs import Run


def eval_at(run: Run, step: int) -> float | None:
    """The last eval at or before ``step``, if the run got there; None where that eval is NaN
    (missing, as :func:`missing_scores` says, not replaced by the eval before it)."""
    before = [value for s, value in run.evals if s <= step]
    reached = run.evals and run.evals[-1][0] >= step
    return score(before[-1]) if before and reached else None


def score(value) -> float | None:
    """A return read from a run, or None where it is missing or not a finite number: a NaN (the
    eval of a diverged policy) compares false with every value, so kept it would make a
    probability of improvement 0.00 [0.00, 0.00] and every mean NaN."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def run_name(run: Run, root: Path) -> str:
    """The run's folder as the report names it: below ``root``, or its own name."""
    try:
        return run.path.relative_to(root).as_posix() if run.path != Path(root) else run.path.name
    except ValueError:
        return str(run.path)


def missing_scores(runs: list[Run], root: Path) -> list[str]:
    """A warning for each run with an eval return that is NaN (or infinite), which the report leaves out."""

    def shown(value) -> str:
        return "NaN" if isinstance(value, float) and math.isnan(value) else repr(value)

    notes = []
    for run in runs:
        keys = ["final_eval_return", "best_eval_return"] if run.status == "completed" else ["best_eval_return"]
        parts = [
            f"{key.replace('_', ' ')} is {shown(value)}"
            for key in keys
            if (value := run.summary.get(key)) is not None and score(value) is None
        ]
        bad = [step for step, value in run.evals if score(value) is None]
        if bad:
            parts.append(f"{len(bad)} of its {len(run.evals)} evals gave no number (first at env step {bad[0]})")
        if parts:
            notes.append(f"Warning: {run_name(run, root)}: {'; '.join(parts)}: left out.")
    return notes


def unrecorded(runs: list[Run], root: Path) -> list[str]:
    """A warning for each run that trained but has no eval records (its ``metrics/`` removed, its eval
    CSV empty): the curves and the ``eval @`` columns leave it out."""
    return [
        f"Warning: {run_name(run, root)}: no eval records (its metrics/ is missing or its eval CSV empty), though "
        f"it ran {run.summary.get('env_steps', 0):,} env steps: left out of the curves and the eval @ columns."
        for run in runs
        if not run.evals and run.summary.get("env_steps")
    ]


def unequal_budgets(groups: dict[str, list[Run]], names: dict[str, str]) -> list[str]:
    """A note for each setting whose completed seeds ended at different env steps (a job resumed past
    the others): its final eval returns pool unlike budgets."""
    notes = []
    for setting, runs in groups.items():
        ends = sorted({r.summary.get("env_steps") for r in runs if r.status == "completed"} - {None})
        if len(ends) > 1:
            notes.append(
                f"Note: {names[setting]}'s seeds ended at different env steps ({', '.join(f'{e:,}' for e in ends)}): "
                "its final eval returns pool unlike budgets; the eval @ columns (--at) compare them at one step."
            )
    return notes


def env_id(run: Run) -> str | None:
    """The gymnasium id of the env the run trained on (its summary's, else its config's)."""
    env_id = run.summary.get("env_id")
    if env_id is None:
        env = run.config.get("env")
        env_id = env.get("id") if isinstance(env, dict) else None
    return None if env_id is None else str(env_id)


def eval_episodes(run: Run) -> str | None:
    """The episodes the run's evaluations played, as ``"1000-step episodes"``: its summary's length,
    else its config's ``eval.max_episode_steps``, else ``env.max_episode_steps``, else the env's
    registered limit (None where none says)."""
    steps = run.summary.get("eval_episode_steps")
    for node in ("eval", "env"):
        part = run.config.get(node)
        if steps is None and isinstance(part, dict):
            steps = part.get("max_episode_steps")
    if steps is None and (env := env_id(run)) is not None and env in gym.registry:  # sacpipe's ids too
        steps = gym.registry[env].max_episode_steps
    return None if steps is None else f"{int(steps)}-step episodes"


def different_tasks(groups: dict[str, list[Run]], names: dict[str, str]) -> str | None:
    """The warning for settings whose eval returns are not on one scale: not all on one env, or
    evaluated on episodes of different lengths (None when they are, or it is unknown)."""
    for fact, unlike, verb in (
        (env_id, "are not all on one env", "runs on"),
        (eval_episodes, "do not all evaluate on episodes of one length", "evaluates on"),
    ):
        facts = {
            setting: sorted({f for r in runs if (f := fact(r)) is not None}, key=natural_key)
            for setting, runs in groups.items()
        }
        if len({f for found in facts.values() for f in found}) < 2:
            continue
        listed = [f"{names[setting]} {verb} {' and '.join(found)}" for setting, found in facts.items() if found]
        listed = [listed[0], *(item.replace(f" {verb} ", " on ", 1) for item in listed[1:])]
        return (
            f"Warning: these settings {unlike} ({', '.join(listed)}): their returns are not comparable, "
            "so no probability of improvement is given, and the performance profile puts different scales on one axis."
        )
    return None


def unreached(runs: list[Run], checkpoints: list[int]) -> list[str]:
    """Notes for checkpoints whose columns are all "–": no run got there, or every run's first
    eval is after it (evals due inside the prefill are skipped)."""
    steps = [s for r in runs for s, _ in r.evals]
    if not steps:
        return (
            [f"no run has an eval yet: nothing at env step {', '.join(f'{c:,}' for c in checkpoints)}."]
            if checkpoints
            else []
        )
    never = [c for c in checkpoints if all(eval_at(r, c) is None for r in runs)]
    early = [c for c in never if c < min(steps)]
    late = [c for c in never if c > max(steps)]
    notes = []
    if early:
        notes.append(
            f"no eval at or before env step {', '.join(f'{c:,}' for c in early)}: the first is at {min(steps):,}."
        )
    if late:
        notes.append(
            f"no run got to env step {', '.join(f'{c:,}' for c in late)}: the furthest eval is at {max(steps):,}."
        )
    return notes


def natural_key(text: str) -> list:
    """Sort key that orders numbers by value: ``steps=30`` before ``steps=100`` before ``steps=1000``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]
