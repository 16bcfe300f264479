"""Compare the runs of a sweep: ``python -m sacpipe.report SWEEP_DIR [--at 100000,300000]``.

Finds every run directory below ``SWEEP_DIR`` (a folder with ``summary.json``, ``config.yaml`` or
Hydra's ``.hydra/``), groups them by setting (the sweep layout ``SWEEP_DIR/<setting>/seed<N>``;
a single run is its own setting) and writes into ``SWEEP_DIR`` (or ``--out``):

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

The statistics follow rliable (Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the
Statistical Precipice"; ``rliable/metrics.py`` and ``library.py``), written here in numpy because
rliable is not a dependency: the IQM is the 25% trimmed mean over all runs and tasks; intervals are
percentile bootstraps that resample runs within each task (stratified); the probability of
improvement is the Mann-Whitney U statistic over the two samples, ties counting a half. TorchRL's
``bootstrap_estimate`` resamples one dimension and has no probability of improvement. A setting is
one task here (one env), so its bootstrap resamples its seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sacpipe.rundir import RESUMES_DIR
from sacpipe.plot import RunFileError, finish_figure, moving_average, read_scalar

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

    try:
        overrides = [str(o) for o in OmegaConf.load(file)]
    except Exception as err:  # OmegaConf's parse errors have no common base below Exception
        raise RunFileError(f"{file} is damaged ({type(err).__name__}): restore it, or remove it") from None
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
        from sacpipe.rundir import LOCK_FILE, RunLock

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


def read_summary(run_dir: Path) -> dict:
    """A run's ``summary.json`` ({} when it has none yet).

    Raises:
        RunFileError: if it is not a JSON object (cut short or edited).
    """
    path = run_dir / SUMMARY
    if not path.is_file():
        return {}
    try:
        summary = json.loads(path.read_text(errors="replace"))
    except ValueError:
        summary = None
    if not isinstance(summary, dict):
        raise RunFileError(
            f"{path} is damaged (not a JSON object): resume the run (resume={run_dir}), which writes it "
            "again, or remove it (the run then shows as stopped)"
        )
    return summary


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
        summary = read_summary(path)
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


# --------------------------------------------------------------------------- statistics (rliable's)

CONFIDENCE = 0.95
REPS = 50_000  # bootstrap resamples of a table's interval (rliable's get_interval_estimates default)
CURVE_REPS = 2_000  # per point of a curve or profile (rliable's create_performance_profile default)
# Below this many seeds a percentile bootstrap CI is too narrow to trust: it never leaves the range
# of the seeds' values (over 2 seeds the 95% CI is exactly their range); rliable's own examples use 5
# or more runs per task.
RELIABLE_SEEDS = 5


def _trimmed(scores: np.ndarray) -> np.ndarray:
    """The 25% trimmed mean over the last two axes (runs, tasks): scipy's ``trim_mean(..., 0.25)``."""
    flat = np.sort(scores.reshape(*scores.shape[:-2], -1), axis=-1)
    cut = int(0.25 * flat.shape[-1])
    return flat[..., cut : flat.shape[-1] - cut].mean(-1)


STATISTICS = {"iqm": _trimmed, "mean": lambda scores: scores.mean(axis=(-2, -1))}


def as_scores(values) -> np.ndarray:
    """``values`` as rliable's score matrix, ``(runs, tasks)``: a flat list is one task's runs."""
    scores = np.asarray(values, dtype=np.float64)
    return scores[:, None] if scores.ndim == 1 else scores


def iqm(values) -> float:
    """Interquartile mean over all runs and tasks (rliable's ``aggregate_iqm``)."""
    return float(_trimmed(as_scores(values)))


def stratified_resamples(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` bootstrap copies of ``scores`` ``(runs, tasks)``: each task's runs drawn with
    replacement from that task's own runs (rliable's ``StratifiedBootstrap``)."""
    runs, tasks = scores.shape
    return scores[rng.integers(0, runs, size=(reps, runs, tasks)), np.arange(tasks)]


def interval_estimate(
    values, statistic: str = "iqm", *, reps: int = REPS, seed: int = 0
) -> tuple[float, float, float] | None:
    """``(estimate, ci_low, ci_high)``: the statistic (``iqm`` or ``mean``) of ``values`` and its
    95% percentile stratified bootstrap interval; the interval is NaN for one run, None for none."""
    scores = as_scores(values)
    if scores.size == 0:
        return None
    reduce = STATISTICS[statistic]
    point = float(reduce(scores))
    if scores.shape[0] < 2:
        return point, float("nan"), float("nan")
    samples = reduce(stratified_resamples(scores, reps, np.random.default_rng(seed)))
    low, high = np.percentile(samples, [50 * (1 - CONFIDENCE), 50 * (1 + CONFIDENCE)])
    return point, float(low), float(high)


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 per task, averaged over tasks; over leading axes of resamples."""
    greater = (x[..., :, None, :] > y[..., None, :, :]).mean(axis=(-3, -2))
    ties = (x[..., :, None, :] == y[..., None, :, :]).mean(axis=(-3, -2))
    return (greater + ties / 2).mean(-1)


def probability_of_improvement(x, y) -> float:
    """The probability that a run of X scores higher than a run of Y on the same task, averaged
    over tasks (rliable's ``probability_of_improvement``: the Mann-Whitney U over ``runs_x × runs_y``)."""
    return float(_improvement(as_scores(x), as_scores(y)))


def improvement_estimate(x, y, *, reps: int = REPS, seed: int = 0) -> tuple[float, float, float]:
    """``probability_of_improvement(x, y)`` and its 95% interval, X and Y resampled independently
    (rliable's ``StratifiedIndependentBootstrap``)."""
    x, y = as_scores(x), as_scores(y)
    rng = np.random.default_rng(seed)
    samples = _improvement(stratified_resamples(x, reps, rng), stratified_resamples(y, reps, rng))
    low, high = np.percentile(samples, [50 * (1 - CONFIDENCE), 50 * (1 + CONFIDENCE)])
    return probability_of_improvement(x, y), float(low), float(high)


def performance_profile(values, taus) -> np.ndarray:
    """The fraction of runs (of all tasks) scoring above each τ (rliable's score distribution)."""
    scores = as_scores(values)
    return (scores[..., None] > np.asarray(taus)).mean(axis=(-3, -2))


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
    names = labels(groups)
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

    written, names = [], labels(groups)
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
                bands = performance_profile(stratified_resamples(as_scores(values), CURVE_REPS, rng), taus)
                low, high = np.percentile(bands, [50 * (1 - CONFIDENCE), 50 * (1 + CONFIDENCE)], axis=0)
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
    names = labels(dict(groups))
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
    except (ValueError, OverflowError):
        parser.error(f"--at={args.at!r}: give comma-separated integers, e.g. 100000,300000")
    if args.window < 1:
        parser.error(f"--window={args.window}: give an integer >= 1")
    try:
        report(args.sweep_dir, at, args.out, args.window)
    except (ReportError, RunFileError) as err:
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
