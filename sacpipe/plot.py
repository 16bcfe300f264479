"""The study's figures from run directories: ``python -m sacpipe.plot RUN_DIR [RUN_DIR ...]``.

Writes PNGs (to ``--out``, by default ``RUN_DIR/figures`` for one run, ``./figures`` for several):

* ``return.png``: episode return vs episode (Figures 1, 3, 5), moving average (``--window``, 20);
* ``reward_per_step.png``: reward per sim step (return / length) vs episode (Figures 4 and 6);
* ``alpha.png``: α vs episode, unsmoothed (Figure 7);
* ``eval_return.png``: deterministic evaluation return vs env steps.

``--x steps`` puts the env step at which each episode ended on the x-axis of the first three
instead of its number: the axis on which a schedule of short episodes and one long session are
compared at the same number of env steps (the study plots by episode).

Session boundaries are dashed vertical lines; several runs are overlaid, labelled by the config
keys that tell them apart (loss, α, schedule, env, seed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sacpipe.cli import fail
from sacpipe.rundir import CSV_DIR
from sacpipe.runs import Run, RunFileError, labels


def load_run(run_dir: Path) -> Run:
    """Read what the figures show of a run directory written by ``sacpipe.main`` (with the CSV logger)."""
    if not run_dir.is_dir():
        fail(f"{run_dir}: no such run directory")
    if not (run_dir / CSV_DIR / "scalars" / "episode" / "return.csv").is_file():
        fail(f"{run_dir}: no episode metrics ({CSV_DIR}/scalars/episode/return.csv); was it run with logger=none?")
    try:
        return Run(run_dir, run_dir.name).read("config", "episode", "episode_steps", "evals")
    except RunFileError as err:
        fail(str(err))


def config_facts(config: dict) -> list[tuple[str, str]]:
    """What a run's config says of the study's choices (env, loss, α, schedule, seed), as facts for
    :func:`sacpipe.runs.labels`."""

    def section(key: str) -> dict:  # {} for a node a damaged config.yaml lost
        node = config.get(key)
        return node if isinstance(node, dict) else {}

    alpha = section("alpha")
    if alpha.get("mode") == "fixed":
        alpha_text = f"fixed α = {alpha.get('value')}"
    else:
        alpha_text = f"auto α (init {alpha.get('init')})"
    return [
        ("env", str(section("env").get("name", "?"))),
        ("loss", str(section("loss").get("name", "?"))),
        ("alpha", alpha_text),
        ("schedule", str(section("schedule").get("name", "single"))),
        ("seed", f"seed {config.get('seed', '?')}"),
    ]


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


def finish_figure(fig, ax, path: Path, xlabel: str, ylabel: str, title: str, legend_size: int = 9) -> None:
    """Label, grid, legend, save as PNG and close: the common end of every figure."""
    import matplotlib.pyplot as plt

    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=legend_size)
    fig.tight_layout()
    fig.savefig(path)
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
        for start in session_starts(run.episode["session"]):
            ax.axvline(x[start - 1], color=color, linestyle="--", linewidth=1, alpha=0.7)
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
    names = labels([config_facts(r.config) for r in runs], [r.path.name for r in runs], ", ")
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "return.png", out / "reward_per_step.png", out / "alpha.png", out / "eval_return.png"]
    x = {"by_steps": by_steps}
    _episode_figure(runs, names, "return", "episode return", "Return per episode", window, paths[0], **x)
    _episode_figure(runs, names, "reward_per_step", "reward per sim step", "Reward per sim step", window, paths[1], **x)
    _episode_figure(runs, names, "alpha", "α", "Temperature α", window, paths[2], smooth=False, **x)
    _eval_figure(runs, names, paths[3])
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sacpipe.plot", description=__doc__.split("\n")[0])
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
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
