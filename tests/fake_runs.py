"""Run folders written by hand, as ``sacpipe.main`` lays them out: for tests of what reads runs back
(plot, report), in milliseconds and without training."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from sacpipe.rundir import CONFIG_FILE, CSV_DIR, HYDRA_DIR, OVERRIDES_FILE, SUMMARY_FILE

# What a run's config.yaml holds of the keys that labels and reports read (the rest left out).
CONFIG = {
    "env": {"name": "halfcheetah", "id": "HalfCheetah-v5", "max_episode_steps": None, "kwargs": {}},
    "alpha": {"mode": "fixed", "value": 1.0},
    "loss": {"name": "value_sac", "gamma": 0.99},
    "schedule": {"name": "single"},
    "logger": {"group": "sweep/a"},
    "total_steps": 2000,
    "seed": 0,
    "threads": 1,
}


def config(**changes) -> dict:
    """:data:`CONFIG` with ``changes``: ``config(env__max_episode_steps=100, seed=1)``."""
    out = json.loads(json.dumps(CONFIG))
    for dotted, value in changes.items():
        *parents, key = dotted.split("__")
        node = out
        for parent in parents:
            node = node.setdefault(parent, {})
        node[key] = value
    return out


def write_csv(run: Path, name: str, rows: list[tuple[int, float]]) -> Path:
    path = run / CSV_DIR / "scalars" / f"{name}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{step},{value}\n" for step, value in rows))
    return path


def write_run(
    run: Path,
    cfg: dict | None = None,
    episode_length: int = 100,
    episodes: int = 10,
    sessions: list[int] | None = None,
    evals: list[tuple[int, float]] | None = None,
    summary: dict | None = None,
    overrides: list[str] | None = None,
) -> Path:
    """A run of ``episodes`` episodes of ``episode_length`` steps (episode i returns i), the session
    of each (``sessions``, default all 0), its evals, ``summary.json`` and Hydra's overrides."""
    run.mkdir(parents=True, exist_ok=True)
    if cfg is not None:
        (run / CONFIG_FILE).write_text(yaml.safe_dump(cfg))
    ends = [episode_length * (i + 1) for i in range(episodes)]
    sessions = sessions or [0] * episodes
    write_csv(run, "episode/return", [(s, float(i)) for i, s in enumerate(ends)])
    write_csv(run, "episode/length", [(s, float(episode_length)) for s in ends])
    write_csv(run, "episode/reward_per_step", [(s, i / episode_length) for i, s in enumerate(ends)])
    write_csv(run, "episode/alpha", [(s, 1.0) for s in ends])
    write_csv(run, "episode/session", [(s, float(k)) for s, k in zip(ends, sessions, strict=True)])
    if evals is not None:
        write_csv(run, "eval/return_mean", evals)
    if summary is not None:
        (run / SUMMARY_FILE).write_text(json.dumps(summary))
    if overrides is not None:
        (run / HYDRA_DIR).mkdir(exist_ok=True)
        (run / HYDRA_DIR / OVERRIDES_FILE).write_text("".join(f"- {o}\n" for o in overrides))
    return run


def completed(final: float, env_id: str = "HalfCheetah-v5", **more) -> dict:
    """A completed run's summary.json."""
    return {"status": "completed", "final_eval_return": final, "best_eval_return": final, "env_id": env_id, **more}
