"""Compare the runs of a sweep: ``python -m sacpipe.report SWEEP_DIR [--at 100000,300000]``.

Finds every run directory below ``SWEEP_DIR`` (:func:`sacpipe.runs.find_runs`), groups them by
setting (the sweep layout ``SWEEP_DIR/<setting>/seed<N>``; a single run is its own setting) and
writes into ``SWEEP_DIR`` (or ``--out``):

* ``report.md``: per setting, seeds done/total, the final deterministic eval return across seeds
  as IQM and mean and the best one as IQM, and the eval return at fixed env-step checkpoints as
  IQM, each with a 95% stratified bootstrap confidence interval, env steps/s, wall time and the
  jobs' statuses (``completed``, ``interrupted``, ``failed``, ``running`` while a
  process trains in it, ``stopped`` for one killed before it wrote a summary); a warning naming
  every setting whose intervals rest on fewer than :data:`RELIABLE_SEEDS` seeds; for exactly two
  settings on the same env, the probability that one improves on the other; then each seed's
  eval return at those checkpoints, final and best, status and env steps/s;
* ``eval_return.png``: eval return vs env steps, IQM across seeds with a 95% bootstrap band;
* ``performance_profile.png``: the fraction of seeds whose final eval return exceeds τ, against τ;
* ``reward_per_step.png``: training reward per sim step (moving average over ``--window``
  episodes), mean across seeds, against env steps (``--x episode``: against the episode).

The table is also printed. A return that is NaN is left out, and settings on different envs are
not compared; both are said in ``report.md`` and on stderr.

The statistics follow rliable (:mod:`sacpipe.stats`). A setting is one task here (one env), so
its bootstrap resamples its seeds.
"""

from __future__ import annotations

import math
import statistics
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from sacpipe.cli import Parser
from sacpipe.plot import finish_figure, moving_average
from sacpipe.report_notes import (
    different_tasks,
    eval_at,
    missing_scores,
    natural_key,
    score,
    unequal_budgets,
    unreached,
    unrecorded,
)
from sacpipe.rundir import written_whole
from sacpipe.runs import NoRunsError, Run, RunFileError, find_runs, labels
from sacpipe.signals import exit_with
from sacpipe.stats import (
    CURVE_REPS,
    RELIABLE_SEEDS,
    improvement_estimate,
    interval_estimate,
    performance_profile,
    profile_interval,
    profile_taus,
)

REPORT_FILE = "report.md"


DEFAULT_FRACTIONS = (0.25, 0.5, 1.0)  # of the furthest eval: the columns without --at


def default_columns(runs: list[Run]) -> list[int]:
    """The env steps of the columns without ``--at``: for each of :data:`DEFAULT_FRACTIONS` of the
    furthest eval, the eval step nearest it (the earlier of two as near), so that every column is
    a step the runs were evaluated at."""
    steps = sorted({s for r in runs for s, _ in r.evals})
    if not steps:
        return []
    return sorted({min(steps, key=lambda s: (abs(s - steps[-1] * f), s)) for f in DEFAULT_FRACTIONS})


def read_runs(root: Path) -> list[Run]:
    """The runs below ``root``, each file the report uses read now, so that a damaged one is
    named before anything is written.

    Raises:
        NoRunsError: if ``root`` is not a directory or holds no run.
        RunFileError: if a file the report reads is damaged.
    """
    try:
        return [run.read("summary", "config", "overrides", "evals", "reward_per_step") for run in find_runs(root)]
    except OSError as err:  # a folder of the sweep this user may not enter (a file's is a RunFileError)
        raise RunFileError(
            f"{err.filename or root}: cannot read it ({err.strerror or err}): give this user read access"
        ) from None


def _fmt(est: tuple[float, float, float] | None) -> str:
    if est is None:
        return "–"
    value, low, high = est
    if math.isnan(low):
        return f"{value:.1f} (1 seed)"
    return f"{value:.1f} [{low:.1f}, {high:.1f}]"


def few_seeds(counts: dict[str, int]) -> str | None:
    """The warning for settings whose intervals rest on fewer than :data:`RELIABLE_SEEDS` seeds."""
    few = {name: n for name, n in counts.items() if 0 < n < RELIABLE_SEEDS}
    if not few:
        return None
    listed = ", ".join(f"{name} ({n})" for name, n in few.items())
    one = (
        " With 1 seed there is no interval at all, and a probability of improvement compares two single runs."
        if min(few.values()) == 1
        else ""
    )
    return (
        f"Warning: fewer than {RELIABLE_SEEDS} seeds behind the 95% CIs of {listed}: a bootstrap over so few "
        "seeds is unreliable (it never leaves the range of the seeds' values; over 2 seeds it is their range). "
        f"Read those intervals as the spread of these seeds, not as where the true value lies.{one}"
    )


def interval_values(runs: list[Run], checkpoints: list[int]) -> tuple[list[float], list[float], list[list[float]]]:
    """What a setting's intervals rest on: the final eval returns, the best ones (a running run's
    summary.json, if any, is the one it last stopped with: left out), and the evals at each checkpoint."""
    ended = [r for r in runs if r.status != "running"]
    bests = [v for r in ended if (v := score(r.summary.get("best_eval_return"))) is not None]
    at = [[v for r in runs if (v := eval_at(r, c)) is not None] for c in checkpoints]
    return final_returns(runs), bests, at


def fewest_behind(runs: list[Run], checkpoints: list[int]) -> int:
    """The fewest seeds behind any of a setting's intervals (final, best, each checkpoint) that
    rests on two or more; the most there are where none does."""
    finals, bests, at = interval_values(runs, checkpoints)
    counts = [len(finals), len(bests), *map(len, at)]
    return min((n for n in counts if n > 1), default=max(counts))


def setting_labels(groups: dict[str, list[Run]]) -> dict[str, str]:
    """Each setting's label: its overrides that not every setting shares (else its folder name)."""
    facts = [
        None if runs[0].overrides is None else [(o.split("=", 1)[0], o) for o in runs[0].overrides]
        for runs in groups.values()
    ]
    return dict(zip(groups, labels(facts, list(groups), " "), strict=True))


def final_returns(runs: list[Run]) -> list[float]:
    """The final eval return of each completed run (what the table's intervals rest on); a NaN
    one is missing (:func:`missing_scores` says so)."""
    done = [r for r in runs if r.status == "completed"]
    return [v for r in done if (v := score(r.summary.get("final_eval_return"))) is not None]


def evals(run: Run) -> list[tuple[int, float]]:
    """The run's evaluations that gave a number (a NaN one is missing)."""
    return [(step, value) for step, value in run.evals if score(value) is not None]


def table(groups: dict[str, list[Run]], checkpoints: list[int]) -> list[str]:
    head = [
        "setting",
        "seeds done/total",
        "final eval IQM [95% CI]",
        "final eval mean [95% CI]",
        "best eval IQM [95% CI]",
    ]
    head += [f"eval @ {c:,}: IQM [95% CI]" for c in checkpoints]
    head += ["env steps/s", "wall time (min)", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = setting_labels(groups)
    for setting, runs in groups.items():
        done = [r for r in runs if r.status == "completed"]
        ended = [r for r in runs if r.status != "running"]
        finals, bests, at_checkpoints = interval_values(runs, checkpoints)
        row = [names[setting], f"{len(done)}/{len(runs)}"]
        row += [_fmt(interval_estimate(finals, "iqm")), _fmt(interval_estimate(finals, "mean"))]
        row.append(_fmt(interval_estimate(bests, "iqm")))
        for at in at_checkpoints:
            row.append(_fmt(interval_estimate(at, "iqm")) + (f" (n={len(at)})" if 1 < len(at) < len(runs) else ""))
        sps = [r.summary["env_steps_per_s"] for r in ended if r.summary.get("env_steps_per_s")]
        wall = [r.summary["wall_time_s"] / 60 for r in ended if r.summary.get("wall_time_s")]
        row.append(f"{statistics.mean(sps):.1f}" if sps else "–")
        row.append(f"{statistics.mean(wall):.1f}" if wall else "–")
        counts = Counter(r.status for r in runs)
        row.append(", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _cell(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}"


def seed_table(groups: dict[str, list[Run]], checkpoints: list[int]) -> list[str]:
    """Each run's own figures, the values the table's intervals rest on: its eval return at each
    checkpoint ("–" before the run got there), its final and best eval, status and env steps/s."""
    head = ["setting", "run", *(f"eval @ {c:,}" for c in checkpoints), "final eval", "best eval"]
    head += ["status", "env steps", "env steps/s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = setting_labels(groups)
    for setting, runs in groups.items():
        for run in runs:
            done = run.status == "completed"
            row = [names[setting], run.path.name, *(_cell(eval_at(run, c)) for c in checkpoints)]
            row.append(_cell(score(run.summary.get("final_eval_return")) if done else None))
            row.append(_cell(score(run.summary.get("best_eval_return")) if run.status != "running" else None))
            sps = run.summary.get("env_steps_per_s") if run.status != "running" else None
            steps = run.summary.get("env_steps")
            row += [run.status, f"{steps:,}" if steps is not None else "–", f"{sps:.1f}" if sps else "–"]
            lines.append("| " + " | ".join(row) + " |")
    return lines


def interval_words(seeds: list[int]) -> str:
    """What a figure's band shows, given the number of seeds behind each setting's curve."""
    if max(seeds, default=0) < 2:
        return "one seed per setting, so no interval"
    if min(seeds) < 2:
        return "95% stratified bootstrap CI (none for a setting of one seed)"
    return "95% stratified bootstrap CI"


def reward_curve(runs: list[Run], window: int, by_steps: bool) -> tuple[np.ndarray, np.ndarray] | None:
    """Training reward per sim step, each run's moving average over ``window`` episodes, averaged
    over the runs: against env steps (each run's curve interpolated onto the steps all of them
    reached, since runs whose episodes fall end them at different steps), or against the episode
    (up to the fewest episodes a run has)."""
    logged = [r.reward_per_step for r in runs]
    curves = [(steps, moving_average(values, window)) for steps, values in logged if len(values)]
    if not curves:
        return None
    if not by_steps:
        n = min(len(values) for _, values in curves)
        return np.arange(1, n + 1), np.mean([values[:n] for _, values in curves], axis=0)
    low, high = max(steps[0] for steps, _ in curves), min(steps[-1] for steps, _ in curves)
    grid = np.unique(np.concatenate([steps[(steps >= low) & (steps <= high)] for steps, _ in curves]))
    return grid, np.mean([np.interp(grid, steps, values) for steps, values in curves], axis=0)


def plot(
    groups: dict[str, list[Run]], out: Path, window: int, finals: dict[str, list[float]], by_steps: bool = True
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written, names = [], setting_labels(groups)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for setting, runs in groups.items():
        steps = sorted({s for r in runs for s, _ in evals(r)})
        xs, means, lows, highs = [], [], [], []
        for step in steps:
            values = [v for r in runs for s, v in evals(r) if s == step]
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
    title = f"Eval return: IQM over seeds, {interval_words([len(runs) for runs in groups.values()])}"
    finish_figure(fig, ax, written[-1], "env steps", "deterministic eval return", title, legend_size=7)

    if any(finals.values()):
        fig, ax = plt.subplots(figsize=(8, 4.5))
        taus = profile_taus([v for values in finals.values() for v in values])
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
        band = interval_words([len(values) for values in finals.values() if values])
        title = f"Performance profile of the final eval return, {band}"
        finish_figure(fig, ax, written[-1], "τ (final eval return)", "fraction of seeds above τ", title, legend_size=7)

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for setting, runs in groups.items():
        curve = reward_curve(runs, window, by_steps)
        if curve is not None:
            n = sum(1 for r in runs if len(r.reward_per_step[1]))
            ax.plot(*curve, label=f"{names[setting]} (n={n})")
    written.append(out / "reward_per_step.png")
    ylabel = f"reward per sim step (moving average, {window} episodes)"
    xlabel = "env steps (prefill included)" if by_steps else "episode"
    finish_figure(fig, ax, written[-1], xlabel, ylabel, "Training reward per step, mean over seeds", legend_size=7)
    return written


def report(
    root: Path, checkpoints: list[int] | None = None, out: Path | None = None, window: int = 20, by_steps: bool = True
) -> Path:
    """Write ``report.md`` and the plots (the reward per step against env steps, or with
    ``by_steps=False`` against the episode); return the report's path. Warnings about what the
    report leaves out or cannot compare go into ``report.md`` and to stderr."""
    runs = read_runs(root)
    groups: dict[str, list[Run]] = defaultdict(list)
    for run in sorted(runs, key=lambda r: natural_key(str(r.path))):
        groups[run.setting].append(run)
    groups = dict(groups)
    if checkpoints is None:
        checkpoints = default_columns(runs)
    out = Path(out or root)
    out.mkdir(parents=True, exist_ok=True)
    lines = table(groups, checkpoints)
    names = setting_labels(groups)
    finals = {setting: final_returns(runs) for setting, runs in groups.items()}
    warning = few_seeds({names[setting]: fewest_behind(runs, checkpoints) for setting, runs in groups.items()})
    if warning:
        lines += ["", warning]
    notes = missing_scores(runs, Path(root)) + unrecorded(runs, Path(root)) + unequal_budgets(groups, names)
    notes += unreached(runs, checkpoints)
    tasks = different_tasks(groups, names)
    if tasks:
        notes.append(tasks)
    elif len(finals) == 2 and all(finals.values()):
        (x_setting, x), (y_setting, y) = finals.items()
        p, low, high = improvement_estimate(x, y)
        interval = f" [95% CI {low:.2f}, {high:.2f}]" if min(len(x), len(y)) > 1 else " (no interval: 1 seed)"
        lines += [
            "",
            f"P({names[x_setting]} > {names[y_setting]}) = {p:.2f}{interval}: the probability "
            f"that a seed of the first scores a higher final eval return than a seed of the second ({len(x)} vs "
            f"{len(y)} seeds).",
        ]
    pngs = plot(groups, out, window, finals, by_steps)
    failed = [r for r in runs if r.status == "failed"]
    text = [f"# Report: {Path(root).resolve()}", "", f"{len(runs)} runs in {len(groups)} settings.", "", *lines, ""]
    if notes:
        text += [*notes, ""]
    text += ["## Each seed", "", *seed_table(groups, checkpoints), ""]
    if failed:
        text += ["## Failed jobs", ""] + [f"- `{r.path}`: {r.summary.get('error', '?')}" for r in failed] + [""]
    text += [f"![{p.stem}]({p.name})" for p in pngs]
    path = out / REPORT_FILE
    with written_whole(path) as partial:
        partial.write_text("\n".join(text) + "\n")
    print("\n".join(lines))
    for note in notes:
        print(f"sacpipe.report: {note}", file=sys.stderr)
    if failed:
        print(f"\n{len(failed)} failed: " + "; ".join(f"{r.path.name} ({r.summary.get('error', '?')})" for r in failed))
    print(f"\nwrote {path} and {', '.join(p.name for p in pngs)}")
    return path


def main(argv: list[str] | None = None) -> None:
    parser = Parser(prog="python -m sacpipe.report", description=__doc__.split("\n")[0])
    parser.add_argument("sweep_dir", type=Path, help="a sweep directory (or one run directory)")
    parser.add_argument(
        "--at",
        default=None,
        help="comma-separated env steps, each run's last eval at or before each, e.g. 100000,300000",
    )
    parser.add_argument("--out", type=Path, default=None, help="where report.md and the PNGs go (default: sweep_dir)")
    parser.add_argument("--window", type=int, default=20, help="moving-average window over episodes")
    parser.add_argument(
        "--x", choices=("steps", "episode"), default="steps", help="x-axis of reward_per_step.png (steps)"
    )
    args = parser.parse_args(argv)
    at = None
    if args.at:
        try:
            steps = [float(x) for x in args.at.split(",")]  # 1e5 is 100000
            at = list(dict.fromkeys(int(x) for x in steps)) if all(x.is_integer() for x in steps) else []
        except (ValueError, OverflowError):
            at = []
        if not at or min(at) < 1:
            parser.error(f"--at={args.at!r}: give comma-separated env steps (integers >= 1), e.g. 100000,300000")
    if args.window < 1:
        parser.error(f"--window={args.window}: give an integer >= 1")
    try:
        report(args.sweep_dir, at, args.out, args.window, by_steps=args.x == "steps")
    except (NoRunsError, RunFileError) as err:
        print(f"sacpipe.report: {err}", file=sys.stderr)
        exit_with(2)
    except BrokenPipeError:  # the reader of the table it prints went away (sacpipe.cli.command)
        raise
    except OSError as err:  # --out a file, or a folder that cannot be written
        print(
            f"sacpipe.report: cannot write the report in {args.out or args.sweep_dir}: {err.strerror or err}",
            file=sys.stderr,
        )
        exit_with(2)
    except KeyboardInterrupt:
        where = args.out or args.sweep_dir
        print(
            f"sacpipe.report: interrupted: {REPORT_FILE} and the figures in {where} may be incomplete", file=sys.stderr
        )
        exit_with(130)


if __name__ == "__main__":
    from sacpipe.cli import command

    command(main)
