"""The study's figures from run directories: ``python -m sacpipe.plot RUN_DIR [RUN_DIR ...]``.

Writes PNGs (to ``--out``, by default ``RUN_DIR/figures`` for one run, ``./figures`` for several):

* ``return.png``: episode return vs episode (Figures 1, 3, 5), moving average (``--window``, 20);
* ``reward_per_step.png``: reward per sim step (return / length) vs episode (Figures 4 and 6);
* ``alpha.png``: α vs episode, unsmoothed (Figure 7);
* ``eval_return.png``: deterministic evaluation return vs env steps.

``--x steps`` puts the env step at which each episode ended on the x-axis of the first three
instead of its number: the axis on which a schedule of short episodes and one long session are
compared at the same number of env steps (the study plots by episode).

Session boundaries are dashed vertical lines; several runs are overlaid, labelled by what their
configs do not share: the study's choices in words (``fixed α = 1``, ``paper_auto``, ``seed 2``),
any other key as ``key=value`` (``env.max_episode_steps=100``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from sacpipe.cli import Parser
from sacpipe.messages import plural
from sacpipe.rundir import CONFIG_FILE, CSV_DIR, SUMMARY_FILE, written_whole
from sacpipe.runs import (
    NoRunsError,
    Run,
    RunFileError,
    config_facts,
    excluded_keys,
    find_runs,
    is_run_dir,
    labels,
)
from sacpipe.signals import fail


def load_run(run_dir: Path) -> Run:
    """Read what the figures show of a run directory written by ``sacpipe.main`` (with the CSV logger)."""
    if not run_dir.is_dir():
        what = "no such run directory" if not run_dir.exists() else "a file, not a run directory"
        fail(f"{run_dir}: {what}: give a run's folder, the one sacpipe.main wrote its config.yaml into")
    # (a CSV record without episode/return.csv has ended no training episode yet: plotted empty, as said)
    if not (run_dir / CSV_DIR / "scalars").is_dir():
        if not is_run_dir(run_dir):
            try:
                inside = find_runs(run_dir)
            except NoRunsError:
                fail(
                    f"{run_dir}: no run here (no {CONFIG_FILE} or {SUMMARY_FILE}): give a run directory of sacpipe.main"
                )
            fail(
                f"{run_dir} is a sweep folder ({plural(len(inside), 'run')} below it): "
                f"compare its settings with python -m sacpipe.report {run_dir}, or plot runs inside it, "
                f"e.g. python -m sacpipe.plot {inside[0].path}"
            )
        fail(
            f"{run_dir}: no metrics ({CSV_DIR}/scalars/); was it run with logger=none? "
            "The figures need the CSV record (logger=csv, the default, or logger.backends=[csv,...])"
        )
    try:
        return Run(run_dir, run_dir.name).read("config", "episode", "episode_steps", "evals")
    except RunFileError as err:
        fail(str(err))
    except OSError as err:  # a folder of the run this user may not enter
        fail(f"{err.filename or run_dir}: cannot read it ({err.strerror or err}): give this user read access")


def run_labels(runs: list[Run]) -> list[str]:
    """A legend label for each run: what its config says that not all of the runs' configs say
    (:func:`sacpipe.runs.config_facts`; the overrides that name no setting, as Hydra excluded them
    from the run's folder name, left out), or its folder name where nothing tells it apart."""
    try:
        # how often a run checkpoints, or whether it draws a bar, changes nothing it learns
        exclude = frozenset({"checkpoint", "progress"}).union(*(excluded_keys(r.path) for r in runs))
    except RunFileError as err:
        fail(str(err))
    facts = config_facts([r.config for r in runs], exclude)
    return labels(facts, [r.path.name for r in runs], ", ")


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` episodes (shorter at the start)."""
    csum = np.cumsum(np.insert(values.astype(float), 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    start = np.maximum(idx - window, 0)
    return (csum[idx] - csum[start]) / (idx - start)


def session_starts(session: np.ndarray) -> list[int]:
    """Episode numbers (1-based) at which a new session begins."""
    if len(session) == 0 or np.isnan(session).all():
        return []
    return [int(i) + 1 for i in np.flatnonzero(np.diff(session) != 0) + 1]


def session_lines(run: Run, by_steps: bool) -> list[float]:
    """Where a session boundary is drawn: the first episode of each new session or, against env
    steps, the step that episode starts at (the previous one's end: episode steps are end steps)."""
    starts = session_starts(run.episode["session"])
    return [float(run.episode_steps[s - 2]) for s in starts] if by_steps else [float(s) for s in starts]


LEGEND_WRAP = 60  # characters per line of a legend entry (a sweep's setting names run long)
LEGEND_INSIDE = 40  # the longest entry, and at most 6 of them, that a legend inside the axes takes


def add_legend(ax, size: int = 9):
    """The legend (none for a figure with nothing to show): inside the axes where it is small,
    else below them with each entry wrapped, where ``tight_layout`` makes room for it, so that no
    entry runs past the figure's edge. Returns it, or None."""
    import textwrap

    handles, labels = ax.get_legend_handles_labels()
    if not labels:
        return None
    if max(map(len, labels)) <= LEGEND_INSIDE and len(labels) <= 6:
        return ax.legend(loc="best", fontsize=size)
    wrapped = [textwrap.fill(label, LEGEND_WRAP) for label in labels]
    return ax.legend(handles, wrapped, loc="upper center", bbox_to_anchor=(0.5, -0.15), fontsize=size, ncol=1)


def finish_figure(fig, ax, path: Path, xlabel: str, ylabel: str, title: str, legend_size: int = 9) -> None:
    """Label, grid, legend, save as PNG and close: the common end of every figure."""
    import matplotlib.pyplot as plt

    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    legend = add_legend(ax, legend_size)
    if (
        legend is not None and legend.get_bbox_to_anchor() is not ax.bbox
    ):  # below the axes: the figure grows by its height
        fig.canvas.draw()
        width, height = fig.get_size_inches()
        fig.set_size_inches(width, height + legend.get_window_extent().height / fig.dpi)
    fig.tight_layout()
    try:
        with written_whole(path) as partial:  # a full disk must not leave an empty PNG in a figure's place
            fig.savefig(partial)
    finally:
        plt.close(fig)


def _episode_figure(runs, names, key, ylabel, title, window, path, smooth=True, by_steps=False):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for i, (run, name) in enumerate(zip(runs, names, strict=True)):
        values = run.episode[key]
        if len(values) == 0 or np.isnan(values).all():
            continue
        x = run.episode_steps if by_steps else np.arange(1, len(values) + 1)
        color = f"C{i}"
        if smooth:
            ax.plot(x, values, color=color, alpha=0.2, linewidth=0.8)
            values = moving_average(values, window)
        ax.plot(x, values, color=color, linewidth=1.8, label=name)
        for start in session_lines(run, by_steps):
            ax.axvline(start, color=color, linestyle="--", linewidth=1, alpha=0.7)
    smoothing = f"moving average over {window} episodes; " if smooth else ""
    xlabel = "env steps (prefill included)" if by_steps else "episode"
    finish_figure(fig, ax, path, xlabel, ylabel, f"{title} ({smoothing}dashed: session starts)")


def _eval_figure(runs, names, path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for i, (run, name) in enumerate(zip(runs, names, strict=True)):
        if run.evals:
            steps, returns = zip(*run.evals, strict=True)
            ax.plot(steps, returns, marker="o", markersize=3, color=f"C{i}", label=name)
    finish_figure(fig, ax, path, "env steps (prefill included)", "deterministic eval return", "Evaluation return")


def plot_runs(run_dirs: list[Path], out: Path, window: int = 20, by_steps: bool = False) -> list[Path]:
    """Write the figures of ``run_dirs`` into ``out`` (episode figures against env steps when
    ``by_steps``); returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    runs = [load_run(Path(d)) for d in run_dirs]
    for run in runs:
        if not len(run.episode["return"]):
            print(f"sacpipe: {run.path}: no episode has ended yet: its curves are empty", file=sys.stderr)
    names = run_labels(runs)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "return.png", out / "reward_per_step.png", out / "alpha.png", out / "eval_return.png"]
    x = {"by_steps": by_steps}
    _episode_figure(runs, names, "return", "episode return", "Return per episode", window, paths[0], **x)
    _episode_figure(runs, names, "reward_per_step", "reward per sim step", "Reward per sim step", window, paths[1], **x)
    _episode_figure(runs, names, "alpha", "α", "Temperature α", window, paths[2], smooth=False, **x)
    _eval_figure(runs, names, paths[3])
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = Parser(prog="python -m sacpipe.plot", description=__doc__.split("\n")[0])
    parser.add_argument("run_dirs", nargs="+", type=Path, help="run directories written by sacpipe.main")
    parser.add_argument("--out", type=Path, help="output folder (default: RUN_DIR/figures, or ./figures)")
    parser.add_argument("--window", type=int, default=20, help="moving-average window in episodes (20)")
    parser.add_argument(
        "--x", choices=("episode", "steps"), default="episode", help="x-axis of the episode figures (episode)"
    )
    args = parser.parse_args(argv)
    if args.window < 1:
        fail(f"--window={args.window} is not allowed: an integer >= 1")
    out = args.out or (args.run_dirs[0] / "figures" if len(args.run_dirs) == 1 else Path("figures"))
    try:
        paths = plot_runs(args.run_dirs, out, args.window, by_steps=args.x == "steps")
    except OSError as err:  # --out a file, or a folder that cannot be written
        fail(f"cannot write the figures in {out}: {err.strerror or err} (give another --out)")
    except KeyboardInterrupt:
        fail(f"interrupted: the figures in {out} may be incomplete; the runs were only read", code=130)
    for path in paths:
        print(path)


if __name__ == "__main__":
    from sacpipe.cli import command

    command(main)
