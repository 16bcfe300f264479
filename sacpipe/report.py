"""Compare the runs of a sweep: ``python -m sacpipe.report SWEEP_DIR [--at 100000,300000]``.

Finds every run directory below ``SWEEP_DIR`` (a folder with ``summary.json``, ``config.yaml`` or
Hydra's ``.hydra/``), groups them by setting (the sweep layout ``SWEEP_DIR/<setting>/seed<N>``;
a single run is its own setting) and writes into ``SWEEP_DIR`` (or ``--out``):

* ``report.md``: per setting, seeds done/total, final and best deterministic eval return across
  seeds as mean and IQM with 95% bootstrap confidence intervals (TorchRL's ``bootstrap_estimate``),
  the eval return at fixed env-step checkpoints (median and range over seeds), env steps/s, wall
  time and the jobs' statuses (``completed``, ``interrupted``, ``failed``, ``running`` while a
  process trains in it, ``stopped`` for one killed before it wrote a summary);
* ``eval_return.png``: eval return vs env steps, mean across seeds with a 95% bootstrap band;
* ``reward_per_step.png``: training reward per sim step vs episode (moving average), mean across seeds.

The table is also printed.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import bootstrap_estimate

from sacpipe.config import RESUMES_DIR
from sacpipe.plot import finish_figure, moving_average, read_scalar

SUMMARY = "summary.json"


class ReportError(ValueError):
    """Nothing to report (bad path, no runs)."""


EXCLUDED_KEYS = {"seed", "+sweeps", "sweeps", "threads", "progress", "logger", "hparams_search"}


def task_overrides(path: Path) -> list[str] | None:
    """The run's Hydra overrides (from ``.hydra/overrides.yaml``), those naming no setting dropped."""
    file = path / ".hydra" / "overrides.yaml"
    if not file.is_file():
        return None
    from omegaconf import OmegaConf

    overrides = [str(o) for o in OmegaConf.load(file)]
    return [o for o in overrides if o.split("=", 1)[0] not in EXCLUDED_KEYS and not o.startswith("hydra.")]


@dataclass
class Run:
    path: Path
    setting: str
    overrides: list[str] | None = None
    summary: dict = field(default_factory=dict)
    evals: list[tuple[int, float]] = field(default_factory=list)
    reward_per_step: list[float] = field(default_factory=list)

    @property
    def status(self) -> str:
        """``running`` while a process trains in it (a resumed run's summary.json still holds the
        status it stopped with), else the summary's status; with no summary: ``running`` for a job
        that has not begun training, ``stopped`` for one that did and was killed."""
        from sacpipe.trainer import LOCK_FILE, RunLock

        if RunLock.held(self.path):
            return "running"
        if "status" in self.summary:
            return self.summary["status"]
        return "stopped" if (self.path / LOCK_FILE).exists() else "running"


def is_run_dir(path: Path) -> bool:
    return (path / SUMMARY).is_file() or (path / "config.yaml").is_file() or (path / ".hydra").is_dir()


def _inside_a_run(path: Path, root: Path) -> bool:
    """Whether ``path`` is a resume's Hydra record, ``RUN/resumes/<time>``, rather than a run."""
    return any(
        parent.name == RESUMES_DIR and is_run_dir(parent.parent)
        for parent in path.parents
        if parent != root and root in parent.parents
    )


def find_runs(root: Path) -> list[Run]:
    """Every run below ``root`` (or ``root`` itself), with its setting's name."""
    root = Path(root)
    if not root.is_dir():
        raise ReportError(f"{root} is not a directory")
    dirs = [root] if is_run_dir(root) else sorted({p.parent for p in root.rglob("*") if p.name in (SUMMARY, ".hydra")})
    dirs = [d for d in dirs if not _inside_a_run(d, root)]
    runs = []
    for path in dirs:
        if path == root:
            setting = root.name
        else:
            rel = path.relative_to(root)
            setting = str(rel.parent) if rel.name.startswith("seed") and len(rel.parts) > 1 else str(rel)
        summary = json.loads((path / SUMMARY).read_text()) if (path / SUMMARY).is_file() else {}
        runs.append(
            Run(
                path,
                setting,
                task_overrides(path),
                summary,
                [(int(step), value) for step, value in zip(*read_scalar(path, "eval/return_mean"), strict=True)],
                read_scalar(path, "episode/reward_per_step")[1].tolist(),
            )
        )
    if not runs:
        raise ReportError(f"no runs below {root} (no summary.json, config.yaml or .hydra/)")
    return runs


def estimate(values: list[float], statistic: str) -> tuple[float, float, float] | None:
    """(estimate, ci_low, ci_high) over seeds; the CI collapses to the value for one seed."""
    if not values:
        return None
    if len(values) == 1:
        return values[0], values[0], values[0]
    out = bootstrap_estimate(
        torch.tensor(values, dtype=torch.float64), statistic=statistic, generator=torch.Generator().manual_seed(0)
    )
    return out["estimate"].item(), out["ci_low"].item(), out["ci_high"].item()


def _fmt(est: tuple[float, float, float] | None) -> str:
    if est is None:
        return "–"
    value, low, high = est
    return f"{value:.1f} [{low:.1f}, {high:.1f}]"


def eval_at(run: Run, step: int) -> float | None:
    """The last eval at or before ``step``, if the run got there."""
    before = [value for s, value in run.evals if s <= step]
    reached = run.evals and run.evals[-1][0] >= step
    return before[-1] if before and reached else None


def labels(groups: dict[str, list[Run]]) -> dict[str, str]:
    """Each setting's label: its overrides that not every setting shares (else its folder name)."""
    per_setting = {name: runs[0].overrides for name, runs in groups.items()}
    known = [set(o) for o in per_setting.values() if o is not None]
    common = set.intersection(*known) if len(known) > 1 else set()
    out = {}
    for name, overrides in per_setting.items():
        distinct = [o for o in overrides or [] if o not in common]
        out[name] = " ".join(distinct) if distinct else name
    return out


def table(groups: dict[str, list[Run]], checkpoints: list[int]) -> list[str]:
    head = [
        "setting",
        "seeds done/total",
        "final eval mean [95% CI]",
        "final eval IQM [95% CI]",
        "best eval mean [95% CI]",
    ]
    head += [f"eval @ {c:,}: median [min, max]" for c in checkpoints]
    head += ["env steps/s", "wall time (min)", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = labels(groups)
    for setting, runs in groups.items():
        done = [r for r in runs if r.status == "completed"]
        finals = [r.summary["final_eval_return"] for r in done if r.summary.get("final_eval_return") is not None]
        bests = [r.summary["best_eval_return"] for r in runs if r.summary.get("best_eval_return") is not None]
        row = [names[setting], f"{len(done)}/{len(runs)}"]
        row += [_fmt(estimate(finals, "mean")), _fmt(estimate(finals, "iqm")), _fmt(estimate(bests, "mean"))]
        for c in checkpoints:
            at = [v for r in runs if (v := eval_at(r, c)) is not None]
            row.append(f"{statistics.median(at):.1f} [{min(at):.1f}, {max(at):.1f}] (n={len(at)})" if at else "–")
        # (a running run's summary.json, if any, is the one it last stopped with: left out)
        ended = [r for r in runs if r.status != "running"]
        sps = [r.summary["env_steps_per_s"] for r in ended if r.summary.get("env_steps_per_s")]
        wall = [r.summary["wall_time_s"] / 60 for r in ended if r.summary.get("wall_time_s")]
        row.append(f"{statistics.mean(sps):.1f}" if sps else "–")
        row.append(f"{statistics.mean(wall):.1f}" if wall else "–")
        counts = Counter(r.status for r in runs)
        row.append(", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
        lines.append("| " + " | ".join(row) + " |")
    return lines


def plot(groups: dict[str, list[Run]], out: Path, window: int) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written, names = [], labels(groups)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for setting, runs in groups.items():
        steps = sorted({s for r in runs for s, _ in r.evals})
        xs, means, lows, highs = [], [], [], []
        for step in steps:
            values = [v for r in runs for s, v in r.evals if s == step]
            est = estimate(values, "mean")
            if est:
                xs.append(step)
                means.append(est[0])
                lows.append(est[1])
                highs.append(est[2])
        if xs:
            (line,) = ax.plot(xs, means, label=f"{names[setting]} (n={len(runs)})")
            ax.fill_between(xs, lows, highs, color=line.get_color(), alpha=0.2)
    written.append(out / "eval_return.png")
    title = "Eval return: mean over seeds, 95% bootstrap CI"
    finish_figure(fig, ax, written[-1], "env steps", "deterministic eval return", title, legend_size=7)

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for setting, runs in groups.items():
        curves = [r.reward_per_step for r in runs if r.reward_per_step]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        mean = [statistics.mean(c[i] for c in curves) for i in range(n)]
        ax.plot(range(1, n + 1), moving_average(np.asarray(mean), window), label=f"{names[setting]} (n={len(curves)})")
    written.append(out / "reward_per_step.png")
    ylabel = f"reward per sim step (moving average, {window})"
    finish_figure(fig, ax, written[-1], "episode", ylabel, "Training reward per step", legend_size=7)
    return written


def natural_key(text: str) -> list:
    """Sort key that orders numbers by value: ``steps=30`` before ``steps=100`` before ``steps=1000``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def report(root: Path, checkpoints: list[int] | None = None, out: Path | None = None, window: int = 20) -> Path:
    """Write ``report.md`` and the plots; return the report's path."""
    runs = find_runs(root)
    groups: dict[str, list[Run]] = defaultdict(list)
    for run in sorted(runs, key=lambda r: natural_key(str(r.path))):
        groups[run.setting].append(run)
    if checkpoints is None:
        longest = max((r.evals[-1][0] for r in runs if r.evals), default=0)
        checkpoints = sorted({int(longest * f) for f in (0.25, 0.5, 1.0) if longest})
    out = Path(out or root)
    out.mkdir(parents=True, exist_ok=True)
    lines = table(dict(groups), checkpoints)
    pngs = plot(dict(groups), out, window)
    failed = [r for r in runs if r.status == "failed"]
    text = [f"# Report: {Path(root).resolve()}", "", f"{len(runs)} runs in {len(groups)} settings.", "", *lines, ""]
    if failed:
        text += ["## Failed jobs", ""] + [f"- `{r.path}`: {r.summary.get('error', '?')}" for r in failed] + [""]
    text += [f"![{p.stem}]({p.name})" for p in pngs]
    path = out / "report.md"
    path.write_text("\n".join(text) + "\n")
    print("\n".join(lines))
    if failed:
        print(f"\n{len(failed)} failed: " + "; ".join(f"{r.path.name} ({r.summary.get('error', '?')})" for r in failed))
    print(f"\nwrote {path} and {', '.join(p.name for p in pngs)}")
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sacpipe.report", description=__doc__.split("\n")[0])
    parser.add_argument("sweep_dir", type=Path, help="a sweep directory (or one run directory)")
    parser.add_argument("--at", default=None, help="comma-separated env-step checkpoints, e.g. 100000,300000")
    parser.add_argument("--out", type=Path, default=None, help="where report.md and the PNGs go (default: sweep_dir)")
    parser.add_argument("--window", type=int, default=20, help="moving-average window over episodes")
    args = parser.parse_args(argv)
    try:
        at = [int(float(x)) for x in args.at.split(",")] if args.at else None
    except ValueError:
        parser.error(f"--at={args.at!r}: give comma-separated integers, e.g. 100000,300000")
    try:
        report(args.sweep_dir, at, args.out, args.window)
    except ReportError as err:
        print(f"sacpipe.report: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
