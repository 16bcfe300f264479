"""The figures of docs/RESULTS.md, from run folders (each figure is skipped when its runs are absent).

    python docs/figures.py [--halfcheetah outputs/sweeps/halfcheetah] \
        [--pendulum outputs/study_small/pendulum_bullet] [--study outputs/study_small] \
        [--study-full outputs/study/sweep] [--suite outputs/suite] [--out docs/figures]

* ``halfcheetah_eval.png``: the ``experiment=halfcheetah`` sweep, deterministic eval return of each
  seed against env steps, their median, and the published anchors of docs/RESULTS.md;
* ``study_fig1_pendulum.png``: the study's Figure 1, pybullet's pendulum, value-SAC, α = 1,
  return per episode;
* ``study_fig3_5_alpha.png``: Figures 3 and 5, HalfCheetah, value-SAC, 1000-step episodes, fixed α = 1
  vs auto α, return per episode;
* ``study_fig4_6_sessions.png``: Figures 4 and 6, each α mode's session schedule against one long
  session, reward per sim step against env steps (two panels);
* ``study_fig7_alpha.png``: Figure 7, α across the sessions of the auto-α schedule;
* ``mujoco_suite.png``: ``experiment=hopper``, ``walker2d`` and ``ant`` (one sweep folder each below
  ``--suite``), each seed's deterministic eval return against env steps, their IQM, and the published
  SAC and CrossQ medians at 100k and 300k (:data:`SUITE_ANCHORS`);
* ``study_full_fig6.png`` and ``study_full_fig7_alpha.png``: ``experiment=study`` at its own scale
  (``--study-full``, a sweep of ``schedule=paper_auto,single``): reward per sim step and the
  deterministic eval return against env steps, the sessions against one long session (Figure 6), and
  α per episode across the sessions (Figure 7); its table (eval at :data:`STUDY_MARKS`, each
  session's last-20-episode reward per sim step and α) is printed as markdown;
* ``study_full_diagnostics.png``: those runs' ``loss.diagnostics`` (mean Q and V, TD and V errors, the
  policy's entropy and log σ, the critics' and V's gradient norms) against env steps, and a markdown
  table of each averaged over the 25k env steps before each of :data:`STUDY_MARKS`;
* ``study_stability.png``: value-SAC against twin-Q at the study's settings (``+sweeps=study_stability``),
  one session, each seed's deterministic eval return, mean Q on the batch, α, TD error, the policy's
  log σ and the critics' gradient norm against env steps.

Moving averages over 20 episodes, as the study's; thin lines are the raw values.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np

from sacpipe.plot import finish_figure, load_run, moving_average, session_lines
from sacpipe.runs import find_runs, read_config, read_scalar, read_summary

# Published deterministic-eval returns on HalfCheetah (env steps -> return), as docs/RESULTS.md quotes them.
ANCHORS = {
    "Tianshou SAC (10 seeds)": {100_000: 6515, 300_000: 9059},
    "Spinning Up SAC": {100_000: 6081, 300_000: 9163},
    "CleanRL SAC": {300_000: 6850},
    "SBX 0.28 defaults, here (1 seed)": {100_000: 4575, 200_000: 5821, 300_000: 6653},
}
STYLE = {"figsize": (7, 3.8), "dpi": 80}
# Median deterministic eval of 10 seeds on gymnasium's v4 envs at 100k / 300k env steps, from the
# per-seed CSVs of the SimbaV2 repository (results/baseline/sac.csv, crossq.csv; CrossQ: UTD 1,
# 2048-wide critics).
SUITE_ANCHORS = {
    "hopper": {"SAC": {100_000: 1017, 300_000: 1866}, "CrossQ": {100_000: 3169, 300_000: 2949}},
    "walker2d": {"SAC": {100_000: 753, 300_000: 3268}, "CrossQ": {100_000: 4726, 300_000: 6036}},
    "ant": {"SAC": {100_000: 792, 300_000: 4273}, "CrossQ": {100_000: 1731, 300_000: 6006}},
}


# Where the full-scale study's deterministic eval is read: after 500k, 1M and 1.5M env steps of training.
STUDY_MARKS = (500_000, 1_000_000, 1_500_000)


def _save(fig, path: Path) -> None:
    """Lay out, save, close and name a figure of several panels."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    print(path)


def _finish(fig, ax, path: Path, xlabel: str, ylabel: str, title: str) -> None:
    finish_figure(fig, ax, path, xlabel, ylabel, title, legend_size=7)
    print(path)


def halfcheetah(sweep: Path, out: Path) -> None:
    import matplotlib.pyplot as plt

    runs = [r for r in find_runs(sweep) if r.evals]
    if not runs:
        return
    fig, ax = plt.subplots(**STYLE)
    for run in runs:
        steps, values = zip(*run.evals, strict=True)
        ax.plot(steps, values, color="C0", alpha=0.35, linewidth=1)
    common = sorted(set.intersection(*({s for s, _ in r.evals} for r in runs)))
    median = [statistics.median(v for r in runs for s, v in r.evals if s == step) for step in common]
    ax.plot(common, median, color="C0", linewidth=2.2, label=f"sacpipe experiment=halfcheetah, median of {len(runs)}")
    for i, (name, points) in enumerate(ANCHORS.items()):
        ax.plot(list(points), list(points.values()), marker="os^D"[i], linestyle="none", color=f"C{i + 1}", label=name)
    ax.axhline(6000, color="grey", linestyle=":", linewidth=1, label="the study's best (~6,000 at ~1.5M)")
    _finish(
        fig,
        ax,
        out / "halfcheetah_eval.png",
        "env steps (prefill included)",
        "deterministic eval return",
        "HalfCheetah-v5: eval return (thin: each seed)",
    )


def suite(root: Path, out: Path) -> None:
    """One panel per env: each seed's eval curve, their IQM at each eval step, the anchors."""
    import matplotlib.pyplot as plt
    from scipy.stats import trim_mean

    envs = [
        env
        for env in SUITE_ANCHORS
        if (root / env).is_dir() and any(r.status == "completed" and r.evals for r in find_runs(root / env))
    ]
    if not envs:
        return
    fig, axes = plt.subplots(1, len(envs), figsize=(4.2 * len(envs), 3.6), dpi=80, squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        runs = [r for r in find_runs(root / env) if r.evals and r.status == "completed"]  # (a running one ends early)
        if not runs:
            continue
        for run in runs:
            steps, values = zip(*run.evals, strict=True)
            ax.plot(steps, values, color="C0", alpha=0.3, linewidth=1)
        common = sorted(set.intersection(*({s for s, _ in r.evals} for r in runs)))
        iqm = [trim_mean([v for r in runs for s, v in r.evals if s == step], 0.25) for step in common]
        ax.plot(common, iqm, color="C0", linewidth=2.2, label=f"sacpipe, IQM of {len(runs)} seeds")
        longest = max(s for r in runs for s, _ in r.evals)
        for i, (name, anchor) in enumerate(SUITE_ANCHORS[env].items()):
            points = {step: value for step, value in anchor.items() if step <= longest}  # those the runs got to
            ax.plot(
                list(points),
                list(points.values()),
                marker="os"[i],
                linestyle="none",
                color=f"C{i + 1}",
                label=f"{name} (median of 10, v4)",
            )
        ax.set(title=f"{env.capitalize()}-v5", xlabel="env steps (prefill included)")
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:.0f}k")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("deterministic eval return")
    _save(fig, out / "mujoco_suite.png")


def _episode_panel(ax, run_dirs: list[tuple[Path, str]], key: str, by_steps: bool, window: int = 20) -> None:
    for i, (path, label) in enumerate(run_dirs):
        run = load_run(path)
        values = run.episode[key]
        x = run.episode_steps if by_steps else np.arange(1, len(values) + 1)
        ax.plot(x, values, color=f"C{i}", alpha=0.2, linewidth=0.7)
        ax.plot(x, moving_average(values, window), color=f"C{i}", linewidth=1.8, label=label)
        for line in session_lines(run, by_steps):
            ax.axvline(line, color=f"C{i}", linestyle="--", linewidth=1, alpha=0.7)


def _runs_of(root: Path, pattern: str) -> list[Path]:
    """The completed runs whose folders match ``pattern`` below ``root``."""
    return sorted(
        p.parent for p in root.glob(f"{pattern}/summary.json") if json.loads(p.read_text())["status"] == "completed"
    )


def pendulum(root: Path, out: Path) -> None:
    import matplotlib.pyplot as plt

    dirs = _runs_of(root, "*/seed*")
    if not dirs:
        return
    fig, ax = plt.subplots(**STYLE)
    _episode_panel(ax, [(d, d.name) for d in dirs], "return", by_steps=False)
    ax.axhline(1000, color="grey", linestyle=":", linewidth=1)
    _finish(
        fig,
        ax,
        out / "study_fig1_pendulum.png",
        "episode",
        "return per episode",
        "Fig. 1: pybullet inverted pendulum, value-SAC, α = 1",
    )


def study(root: Path, out: Path) -> None:
    import matplotlib.pyplot as plt

    single = {a: _runs_of(root, f"alpha={a},schedule=single/seed0") for a in ("fixed", "auto")}
    if all(single.values()):
        fig, ax = plt.subplots(**STYLE)
        _episode_panel(ax, [(single["fixed"][0], "fixed α = 1"), (single["auto"][0], "auto α")], "return", False)
        _finish(
            fig,
            ax,
            out / "study_fig3_5_alpha.png",
            "episode (1000 steps each)",
            "return per episode",
            "Figs. 3, 5: HalfCheetah, value-SAC, fixed vs auto α",
        )
    pairs = [("fixed", "paper_fixed_small"), ("auto", "paper_auto_small")]
    found = [(a, s) for a, s in pairs if single[a] and _runs_of(root, f"alpha={a},schedule={s}/seed0")]
    if found:
        fig, axes = plt.subplots(1, len(found), figsize=(7 * len(found) / 1.4, 3.8), dpi=80, squeeze=False)
        for ax, (alpha, schedule) in zip(axes[0], found, strict=True):
            sessions = _runs_of(root, f"alpha={alpha},schedule={schedule}/seed0")[0]
            _episode_panel(ax, [(single[alpha][0], "one session"), (sessions, schedule)], "reward_per_step", True)
            ax.set(xlabel="env steps", ylabel="reward per sim step", title=f"α {alpha}: sessions vs one session")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        _save(fig, out / "study_fig4_6_sessions.png")
    auto = _runs_of(root, "alpha=auto,schedule=paper_auto_small/seed0")
    if auto:
        fig, ax = plt.subplots(**STYLE)
        run = load_run(auto[0])
        ax.plot(np.arange(1, len(run.episode["alpha"]) + 1), run.episode["alpha"], label="paper_auto_small")
        for line in session_lines(run, by_steps=False):  # against the episode number
            ax.axvline(line, color="grey", linestyle="--", linewidth=1)
        ax.set_yscale("log")
        _finish(
            fig,
            ax,
            out / "study_fig7_alpha.png",
            "episode",
            "α (log scale)",
            "Fig. 7: α across the sessions (reset to 1 at each start)",
        )


def _study_full_runs(root: Path) -> dict[str, Path]:
    """The full-scale study's runs by schedule name (``paper_auto``, ``single``), from their
    configs; completed or not (a figure of a run in progress shows how far it got), each once it
    has ended an episode."""
    found = {}
    for run in find_runs(root):
        schedule = run.config.get("schedule", {}).get("name")
        if schedule and (run.path / "metrics" / "scalars" / "episode").is_dir():
            found.setdefault(schedule, run.path)
    return dict(sorted(found.items(), key=lambda item: item[0] == "single"))  # the sessions first


def _prefill_steps(path: Path) -> int:
    """The run's random prefill in env steps: its summary's, or, for a run that has not stopped
    yet (no summary), where its first training episode began (that episode's end less its length)."""
    summary = read_summary(path)
    if summary.get("prefill_steps") is not None:
        return int(summary["prefill_steps"])
    run = load_run(path)
    length = run.episode["length"]
    return int(run.episode_steps[0] - length[0]) if len(length) and np.isfinite(length[0]) else 0


def study_full_table(runs: dict[str, Path]) -> list[str]:
    """Markdown rows: per run, the eval at the marks (counted after the prefill), and per session
    its episodes, last-20-episode reward per sim step and α at its end."""
    lines = ["| run | session | episodes × steps | " + " | ".join(f"eval @ {m:,}" for m in STUDY_MARKS)]
    lines[0] += " | reward per sim step, last 20 episodes | α at the session's end |"
    lines.append("|" + "---|" * (len(STUDY_MARKS) + 5))
    for schedule, path in runs.items():
        run = load_run(path)
        prefill = _prefill_steps(path)
        marks = []
        for mark in STUDY_MARKS:
            at = [v for s, v in run.evals if s <= prefill + mark]
            reached = run.evals and run.evals[-1][0] >= prefill + mark
            marks.append(f"{at[-1]:,.0f}" if at and reached else "–")
        session = run.episode["session"]
        for i, number in enumerate(sorted({int(x) for x in session[~np.isnan(session)]})):
            rows = np.flatnonzero(session == number)
            length = run.episode["length"][rows]
            length = length[np.isfinite(length)]  # (a row being written is NaN)
            steps = f"{len(rows)} × {int(np.max(length))}" if len(length) else f"{len(rows)}"
            reward = run.episode["reward_per_step"][rows][-20:].mean()
            alpha = run.episode["alpha"][rows][-1]
            cells = marks if i == 0 else [""] * len(marks)
            lines.append(f"| {schedule if i == 0 else ''} | {number + 1} | {steps} | " + " | ".join(cells))
            lines[-1] += f" | {reward:.2f} | {alpha:.3g} |"
    return lines


def _millions(x: float, _) -> str:
    """An env-step tick in millions, with as many digits as the tick needs (0.05M, 0.5M, 1.5M)."""
    return f"{x / 1e6:.3g}M" if x else "0"


def study_full(root: Path, out: Path) -> None:
    import matplotlib.pyplot as plt

    runs = _study_full_runs(root)
    if not runs:
        return
    names = {
        s: {"paper_auto": "Fig. 6 sessions (paper_auto)", "single": "one session (single)"}.get(s, s) for s in runs
    }
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), dpi=80)
    _episode_panel(axes[0], [(path, names[s]) for s, path in runs.items()], "reward_per_step", True)
    axes[0].set(ylabel="reward per sim step", title="Fig. 6 at full scale: reward per sim step")
    for i, (schedule, path) in enumerate(runs.items()):
        steps, values = zip(*load_run(path).evals, strict=True) if load_run(path).evals else ((), ())
        axes[1].plot(steps, values, color=f"C{i}", marker=".", label=names[schedule])
    prefill = _prefill_steps(next(iter(runs.values())))
    for mark in STUDY_MARKS:
        axes[1].axvline(prefill + mark, color="grey", linestyle=":", linewidth=1)
    axes[1].set(ylabel="deterministic eval return (5 episodes)", title="eval; dotted: 500k, 1M, 1.5M after the prefill")
    for ax in axes:
        ax.set_xlabel("env steps (prefill included)")
        ax.xaxis.set_major_formatter(_millions)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    seeds = sorted({read_config(path).get("seed") for path in runs.values()})
    fig.suptitle(
        f"experiment=study: value-SAC, auto α reset per session, seed {', '.join(map(str, seeds))}", fontsize=10
    )
    _save(fig, out / "study_full_fig6.png")
    sessions = {s: path for s, path in runs.items() if len(read_config(path)["schedule"]["sessions"]) > 1}
    if sessions:
        # Left, the study's Fig. 7: α per episode of the sessions run. Right, both arms against env
        # steps, where one long session's 1000-step episodes and the sessions' shorter ones line up.
        fig, axes = plt.subplots(1, 2, figsize=(12, 4), dpi=80)
        for i, (schedule, path) in enumerate(runs.items()):
            run = load_run(path)
            if schedule in sessions:
                axes[0].plot(np.arange(1, len(run.episode["alpha"]) + 1), run.episode["alpha"], color=f"C{i}")
                for line in session_lines(run, by_steps=False):
                    axes[0].axvline(line, color="grey", linestyle="--", linewidth=1)
            axes[1].plot(run.episode_steps, run.episode["alpha"], color=f"C{i}", label=names[schedule])
        axes[0].set(xlabel="episode", title=f"Fig. 7 at full scale: α per episode, {', '.join(sessions)}")
        axes[1].set(
            xlabel="env steps (prefill included)", title="α against env steps, reset to 1 at each session start"
        )
        axes[1].xaxis.set_major_formatter(_millions)
        axes[1].legend(fontsize=7)
        for ax in axes:
            ax.set(yscale="log", ylabel="α (log scale)")
            ax.grid(alpha=0.3)
        _save(fig, out / "study_full_fig7_alpha.png")
    print("\n".join(study_full_table(runs)))
    study_full_diagnostics(runs, out)


# The full-scale study's diagnostics (loss.diagnostics=true), as figure panels and table columns:
# (scalar, its column, its panel's title, the panel's y scale).
STUDY_DIAGNOSTICS = (
    ("train/state_action_value", "mean Q", "mean Q(s, a) on the batch", "linear"),
    ("train/state_value", "mean V", "mean V(s)", "linear"),
    ("train/td_error", "TD error", "TD error |Q − r − γ V̂(s')|", "log"),
    ("train/value_error", "V error", "V error |V − (min Q − α log π)|", "log"),
    ("train/entropy", "entropy", "policy entropy −log π", "linear"),
    ("train/policy_log_std", "log σ", "policy mean log σ", "linear"),
    ("train/grad_norm_critic", "critics' grad norm", "critics' grad norm", "log"),
    ("train/grad_norm_value", "V's grad norm", "V's grad norm", "log"),
)


def study_full_diagnostics(
    runs: dict[str, Path], out: Path, marks: tuple[int, ...] = STUDY_MARKS, window: int = 25_000
) -> None:
    """``study_full_diagnostics.png`` (each diagnostic against env steps, the sessions' starts
    dashed) and a markdown table of each diagnostic's mean over the ``window`` env steps before
    each of ``marks`` (env steps after the prefill), for the runs that logged them."""
    import matplotlib.pyplot as plt

    logged = {s: path for s, path in runs.items() if read_scalar(path, "train/td_error")[0].size}
    if not logged:
        return
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.4), dpi=80)
    for i, (schedule, path) in enumerate(logged.items()):
        for ax, (name, *_) in zip(axes.flat, STUDY_DIAGNOSTICS, strict=True):
            steps, values = read_scalar(path, name)
            ax.plot(steps, values, color=f"C{i}", linewidth=0.8, label=schedule)
        for line in session_lines(load_run(path), by_steps=True):
            for ax in axes.flat:
                ax.axvline(line, color=f"C{i}", linestyle="--", linewidth=0.8, alpha=0.6)
    for ax, (_, _, title, scale) in zip(axes.flat, STUDY_DIAGNOSTICS, strict=True):
        ax.set(title=title, yscale=scale, xlabel="env steps (prefill included)")
        ax.xaxis.set_major_formatter(_millions)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("experiment=study: diagnostics on the training batch, session starts dashed", fontsize=10)
    _save(fig, out / "study_full_diagnostics.png")
    lines = ["| run | after | " + " | ".join(column for _, column, *_ in STUDY_DIAGNOSTICS) + " |"]
    lines.append("|" + "---|" * (len(STUDY_DIAGNOSTICS) + 2))
    for schedule, path in logged.items():
        prefill = _prefill_steps(path)
        for mark in marks:
            cells = []
            for name, *_ in STUDY_DIAGNOSTICS:
                steps, values = read_scalar(path, name)
                inside = (steps > prefill + mark - window) & (steps <= prefill + mark)
                reached = steps.size and steps[-1] >= prefill + mark
                cells.append(f"{np.mean(values[inside]):.3g}" if reached and inside.any() else "–")
            lines.append(f"| {schedule} | {mark:,} | " + " | ".join(cells) + " |")
    print("\n".join(lines))


def stability(root: Path, out: Path) -> None:
    """Every completed run of the ``study_stability`` sweep (one still running would end its
    curves early, as if it had stopped)."""
    import matplotlib.pyplot as plt

    runs = [r for r in sorted(root.glob("*loss=*/seed*")) if read_summary(r).get("status") == "completed"]
    if not runs:
        return
    panels = [
        ("eval/return_mean", "deterministic eval return", "linear"),
        ("train/state_action_value", "mean Q(s, a) on the batch", "linear"),
        ("train/alpha", "α", "log"),
        ("train/td_error", "mean |Q − its target| (TD error)", "linear"),
        ("train/policy_log_std", "the policy's mean log σ", "linear"),
        ("train/grad_norm_critic", "critics' gradient norm", "log"),
    ]
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.4), dpi=80)
    for run in runs:
        loss = "value_sac" if "loss=value_sac" in run.parent.name else "twin_q"
        seed = int(run.name.removeprefix("seed"))
        style = {"color": f"C{seed}", "linestyle": "-" if loss == "value_sac" else "--", "linewidth": 1.2}
        for ax, (name, _, _) in zip(axes.flat, panels, strict=True):
            steps, values = read_scalar(run, name)
            ax.plot(steps, values, label=f"{loss} seed {seed}", **style)
    for ax, (_, ylabel, scale) in zip(axes.flat, panels, strict=True):
        ax.set(xlabel="env steps", ylabel=ylabel, yscale=scale)
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:.0f}k")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("HalfCheetah, the study's settings (lr 3e-4, 50 x 500 prefill, auto α, one session)", fontsize=10)
    _save(fig, out / "study_stability.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--halfcheetah", type=Path, default=Path("outputs/sweeps/halfcheetah"))
    parser.add_argument("--pendulum", type=Path, default=Path("outputs/study_small/pendulum_bullet"))
    parser.add_argument("--study", type=Path, default=Path("outputs/study_small"))
    parser.add_argument("--study-full", type=Path, default=Path("outputs/study/sweep"))
    parser.add_argument("--stability", type=Path, default=Path("outputs/study_stability"))
    parser.add_argument("--suite", type=Path, default=Path("outputs/suite"))
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "figures")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.halfcheetah.is_dir():
        halfcheetah(args.halfcheetah, args.out)
    if args.pendulum.is_dir():
        pendulum(args.pendulum, args.out)
    if args.study.is_dir():
        study(args.study, args.out)
    if args.study_full.is_dir():
        study_full(args.study_full, args.out)
    if args.stability.is_dir():
        stability(args.stability, args.out)
    if args.suite.is_dir():
        suite(args.suite, args.out)


if __name__ == "__main__":
    main()
