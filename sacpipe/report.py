"""Compare the runs of a sweep: ``python -m sacpipe.report SWEEP_DIR [--at 100000,300000]``.

Finds every run directory below ``SWEEP_DIR`` (:func:`sacpipe.runs.find_runs`), groups them by
setting (the sweep layout ``SWEEP_DIR/<setting>/seed<N>``; a single run is its own setting) and
writes into ``SWEEP_DIR`` (or ``--out``):

* ``report.md``: per setting, seeds done/total, the final deterministic eval return across seeds
  as IQM and mean and the best one as IQM, each with a 95% stratified bootstrap confidence interval,
  the eval return at fixed env-step checkpoints (median and range over seeds), env steps/s, wall
  time and the jobs' statuses (``completed``, ``interrupted``, ``failed``, ``running`` while a
  process trains in it, ``stopped`` for one killed before it wrote a summary); a warning naming
  every setting whose intervals rest on fewer than :data:`RELIABLE_SEEDS` seeds; for exactly two
  settings, the probability that one improves on the other;
* ``eval_return.png``: eval return vs env steps, IQM across seeds with a 95% bootstrap band;
* ``performance_profile.png``: the fraction of seeds whose final eval return exceeds τ, against τ;
* ``reward_per_step.png``: training reward per sim step vs episode (moving average), mean across seeds.

The table is also printed.

The statistics follow rliable (:mod:`sacpipe.stats`). A setting is one task here (one env), so
its bootstrap resamples its seeds.
"""

from __future__ import annotations

import argparse
import math
import re
import statistics
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from sacpipe.plot import finish_figure, moving_average
from sacpipe.runs import NoRunsError, Run, RunFileError, find_runs, labels
from sacpipe.stats import (
    CURVE_REPS,
    RELIABLE_SEEDS,
    improvement_estimate,
    interval_estimate,
    performance_profile,
    profile_interval,
)

REPORT_FILE = "report.md"


def read_runs(root: Path) -> list[Run]:
    """The runs below ``root``, each file the report uses read now, so that a damaged one is
    named before anything is written.

    Raises:
        NoRunsError: if ``root`` is not a directory or holds no run.
        RunFileError: if a file the report reads is damaged.
    """
    return [run.read("summary", "overrides", "evals", "reward_per_step") for run in find_runs(root)]


def _fmt(est: tuple[float, float, float] | None) -> str:
    if est is None:
        return "–"
    value, low, high = est
    if math.isnan(low):
        return f"{value:.1f} (1 seed)"
    return f"{value:.1f} [{low:.1f}, {high:.1f}]"


def few_seeds(counts: dict[str, int]) -> str | None:
    """The warning for settings whose intervals rest on fewer than :data:`RELIABLE_SEEDS` seeds."""
    few = {name: n for name, n in counts.items() if 1 < n < RELIABLE_SEEDS}
    if not few:
        return None
    listed = ", ".join(f"{name} ({n})" for name, n in few.items())
    return (
        f"Warning: fewer than {RELIABLE_SEEDS} seeds behind the 95% CIs of {listed}: a bootstrap over so few "
        "seeds is unreliable (it never leaves the range of the seeds' values; over 2 seeds it is their range). "
        "Read those intervals as the spread of these seeds, not as where the true value lies."
    )


def eval_at(run: Run, step: int) -> float | None:
    """The last eval at or before ``step``, if the run got there."""
    before = [value for s, value in run.evals if s <= step]
    reached = run.evals and run.evals[-1][0] >= step
    return before[-1] if before and reached else None


def setting_labels(groups: dict[str, list[Run]]) -> dict[str, str]:
    """Each setting's label: its overrides that not every setting shares (else its folder name)."""
    facts = [
        None if runs[0].overrides is None else [(o.split("=", 1)[0], o) for o in runs[0].overrides]
        for runs in groups.values()
    ]
    return dict(zip(groups, labels(facts, list(groups), " "), strict=True))


def final_returns(runs: list[Run]) -> list[float]:
    """The final eval return of each completed run (what the table's intervals rest on)."""
    done = [r for r in runs if r.status == "completed"]
    return [r.summary["final_eval_return"] for r in done if r.summary.get("final_eval_return") is not None]


def table(groups: dict[str, list[Run]], checkpoints: list[int]) -> list[str]:
    head = [
        "setting",
        "seeds done/total",
        "final eval IQM [95% CI]",
        "final eval mean [95% CI]",
        "best eval IQM [95% CI]",
    ]
    head += [f"eval @ {c:,}: median [min, max]" for c in checkpoints]
    head += ["env steps/s", "wall time (min)", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = setting_labels(groups)
    for setting, runs in groups.items():
        done = [r for r in runs if r.status == "completed"]
        finals = final_returns(runs)
        bests = [r.summary["best_eval_return"] for r in runs if r.summary.get("best_eval_return") is not None]
        row = [names[setting], f"{len(done)}/{len(runs)}"]
        row += [_fmt(interval_estimate(finals, "iqm")), _fmt(interval_estimate(finals, "mean"))]
        row.append(_fmt(interval_estimate(bests, "iqm")))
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

    written, names = [], setting_labels(groups)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for setting, runs in groups.items():
        steps = sorted({s for r in runs for s, _ in r.evals})
        xs, means, lows, highs = [], [], [], []
        for step in steps:
            values = [v for r in runs for s, v in r.evals if s == step]
            est = interval_estimate(values, "iqm", reps=CURVE_REPS)
            if est:
                xs.append(step)
                means.append(est[0])
                lows.append(est[1])
                highs.append(est[2])
        if xs:
            (line,) = ax.plot(xs, means, label=f"{names[setting]} (n={len(runs)})")
            ax.fill_between(xs, lows, highs, color=line.get_color(), alpha=0.2)
    written.append(out / "eval_return.png")
    title = "Eval return: IQM over seeds, 95% stratified bootstrap CI"
    finish_figure(fig, ax, written[-1], "env steps", "deterministic eval return", title, legend_size=7)

    finals = {setting: final_returns(runs) for setting, runs in groups.items()}
    if any(finals.values()):
        fig, ax = plt.subplots(figsize=(8, 4.5))
        every = [v for values in finals.values() for v in values]
        taus = np.linspace(min(every), max(every), 200)
        rng = np.random.default_rng(0)
        for setting, values in finals.items():
            if not values:
                continue
            (line,) = ax.step(taus, performance_profile(values, taus), where="post")
            line.set_label(f"{names[setting]} (n={len(values)})")
            if len(values) > 1:
                low, high = profile_interval(values, taus, rng)
                ax.fill_between(taus, low, high, step="post", color=line.get_color(), alpha=0.2)
        written.append(out / "performance_profile.png")
        title = "Performance profile of the final eval return, 95% stratified bootstrap CI"
        finish_figure(fig, ax, written[-1], "τ (final eval return)", "fraction of seeds above τ", title, legend_size=7)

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
    runs = read_runs(root)
    groups: dict[str, list[Run]] = defaultdict(list)
    for run in sorted(runs, key=lambda r: natural_key(str(r.path))):
        groups[run.setting].append(run)
    if checkpoints is None:
        longest = max((r.evals[-1][0] for r in runs if r.evals), default=0)
        checkpoints = sorted({int(longest * f) for f in (0.25, 0.5, 1.0) if longest})
    out = Path(out or root)
    out.mkdir(parents=True, exist_ok=True)
    lines = table(dict(groups), checkpoints)
    names = setting_labels(dict(groups))
    finals = {names[setting]: final_returns(runs) for setting, runs in groups.items()}
    warning = few_seeds({name: len(values) for name, values in finals.items()})
    if warning:
        lines += ["", warning]
    if len(finals) == 2 and all(finals.values()):
        (x_name, x), (y_name, y) = finals.items()
        p, low, high = improvement_estimate(x, y)
        lines += [
            "",
            f"P({x_name} > {y_name}) = {p:.2f} [95% CI {low:.2f}, {high:.2f}]: the probability that a seed of the "
            f"first scores a higher final eval return than a seed of the second ({len(x)} vs {len(y)} seeds).",
        ]
    pngs = plot(dict(groups), out, window)
    failed = [r for r in runs if r.status == "failed"]
    text = [f"# Report: {Path(root).resolve()}", "", f"{len(runs)} runs in {len(groups)} settings.", "", *lines, ""]
    if failed:
        text += ["## Failed jobs", ""] + [f"- `{r.path}`: {r.summary.get('error', '?')}" for r in failed] + [""]
    text += [f"![{p.stem}]({p.name})" for p in pngs]
    path = out / REPORT_FILE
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
    except (ValueError, OverflowError):
        parser.error(f"--at={args.at!r}: give comma-separated integers, e.g. 100000,300000")
    if args.window < 1:
        parser.error(f"--window={args.window}: give an integer >= 1")
    try:
        report(args.sweep_dir, at, args.out, args.window)
    except (NoRunsError, RunFileError) as err:
        print(f"sacpipe.report: {err}", file=sys.stderr)
        sys.exit(2)
    except OSError as err:  # --out a file, or a folder that cannot be written
        print(
            f"sacpipe.report: cannot write the report in {args.out or args.sweep_dir}: {err.strerror or err}",
            file=sys.stderr,
        )
        sys.exit(2)


if __name__ == "__main__":
    main()
