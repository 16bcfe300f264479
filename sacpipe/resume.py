"""Resuming a run: which checkpoint, with which config, and which overrides may change.

``python -m sacpipe.main resume=RUN_DIR`` continues the run in ``RUN_DIR`` from its newest
complete checkpoint (or ``resume=RUN_DIR/checkpoints/checkpoint-N`` from that one) with the
config it was started with, read from the checkpoint. Overrides that do not change the
experiment may come with it (:data:`RESUMABLE`: e.g. ``total_steps=2000000`` to train further,
``logger=wandb``, ``eval.every=10000``); any other is refused, naming it, before anything is
loaded. In a sweep (``--multirun``), a job whose folder already holds a run continues it: the
same command with the same ``hydra.sweep.dir`` picks up where each job stopped (and a SLURM job
that submitit requeues does it by itself); finished jobs are not run again.
"""

from __future__ import annotations

import sys
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from sacpipe.checkpoint import (
    CheckpointLoadError,
    another_runs,
    checkpoints_in,
    find_checkpoint,
    read_json_component,
)
from sacpipe.config import ConfigError
from sacpipe.rundir import CHECKPOINT_DIR, CONFIG_FILE, HYDRA_DIR, RUN_RECORDS, SUMMARY_FILE, run_dir_of, set_aside
from sacpipe.runs import RunFileError, read_config, read_summary
from sacpipe.schemas import with_schema_defaults

# Top-level config keys (and groups) that a resume may change: how long, how often to evaluate,
# log and checkpoint, where to log, how it runs. Everything else defines the experiment.
RESUMABLE = (
    "total_steps",
    "eval",
    "logger",
    "checkpoint",
    "progress",
    "threads",
    "device",
    "compile",
    "compile_mode",
    "cudagraphs",
    "resume",
)
# Keys under those that still define the experiment: what an eval return sums over (a run's evaluations
# change scale if its episodes do).
FIXED_WITHIN = ("eval.max_episode_steps",)


def defines_experiment(key: str) -> bool:
    """Whether a config key (``a.b.c``) defines the experiment, so that a resume may not change it."""
    return key.split(".")[0].split("/")[0] not in RESUMABLE or any(
        key == fixed or key.startswith(fixed + ".") or fixed.startswith(key + ".") for fixed in FIXED_WITHIN
    )


class ResumeError(ValueError):
    """A resume that cannot go ahead as asked (a refused override, nothing to resume)."""


def override_key(override: str) -> str:
    """``a.b=c`` -> ``a.b``; ``+x=1`` -> ``x``; ``logger=wandb`` -> ``logger``; ``a@b=c`` -> ``a``."""
    key = override.partition("=")[0].lstrip("+~")
    return key.partition("@")[0]


def refused_overrides(overrides: list[str]) -> list[str]:
    return [o for o in overrides if defines_experiment(override_key(o))]


_ABSENT = object()


def same_as_run(saved: DictConfig, composed: DictConfig, key: str) -> bool:
    """Whether an override of ``key`` gives the value the run has (the command it was started with,
    given again): such an override changes nothing. A key the run's config lacks (a preset such as
    ``experiment``, which sets other keys) is never the same."""
    ours = OmegaConf.select(saved, key, default=_ABSENT)
    if ours is _ABSENT:
        return False
    theirs = OmegaConf.select(composed, key, default=_ABSENT)

    def plain(value):
        return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value

    return plain(ours) == plain(theirs)


def refusal(refused: list[str]) -> ResumeError:
    within = any(override_key(o).split(".")[0] in RESUMABLE for o in refused)  # such as eval.max_episode_steps
    return ResumeError(
        f"resume: {', '.join(refused)} would change the experiment, and a resumed run keeps the config it "
        "was started with; on resume only these may change: "
        + ", ".join(k for k in RESUMABLE if k != "resume")
        + (f", not {', '.join(FIXED_WITHIN)}" if within else "")
        + " (start a new run for another config)"
    )


def saved_config(checkpoint: Path) -> DictConfig:
    """The config a checkpoint's run was started with (keys added to sacpipe since: their defaults)."""
    return with_schema_defaults(read_json_component(checkpoint, "config"))


def nothing_to_resume(run_dir: Path) -> str:
    """What to do with a run that has no checkpoint to go on from: one that stopped before its first
    (a second signal during its prefill, a kill -9) is started again, since a resume cannot; one whose
    summary says it had checkpoints (a finished run whose checkpoints/ was removed) is said as such."""
    try:
        summary = read_summary(run_dir) if (run_dir / SUMMARY_FILE).is_file() else {}
    except RunFileError:
        summary = {}
    if summary.get("status") == "completed" or summary.get("last_checkpoint"):
        return (
            f"{run_dir} holds a run ({summary.get('status')} at env step {summary.get('env_steps')}) whose "
            f"checkpoints are gone from {run_dir / CHECKPOINT_DIR}: nothing can continue it (a checkpoint holds "
            "its networks and replay buffer); its records stay as they are"
        )
    return (
        f"{run_dir} holds a run that stopped before its first checkpoint, so there is nothing to resume: "
        f"start it again with a new hydra.run.dir, or remove {run_dir} and start it there"
    )


def resume_target(path: str | Path) -> tuple[Path, Path]:
    """``(run_dir, checkpoint)`` for ``resume=path`` (a run directory or one of its checkpoints).

    Raises:
        ResumeError: if ``path`` is a run directory that holds no checkpoint (:func:`nothing_to_resume`).
    """
    run_dir = run_dir_of(path)
    stopped_early = (run_dir / SUMMARY_FILE).is_file() and not checkpoints_in(run_dir / CHECKPOINT_DIR)
    if run_dir == Path(path).expanduser() and stopped_early:
        raise ResumeError(nothing_to_resume(run_dir))
    checkpoint = find_checkpoint(path)
    if (foreign := another_runs(checkpoint, run_dir_of(checkpoint))) is not None:  # one named: refused
        raise ResumeError(f"{foreign}: resume= goes on with a run's own checkpoints only (copy a run whole)")
    return run_dir_of(checkpoint), checkpoint


def resumed_config(checkpoint: Path, composed: DictConfig, overrides: list[str], groups: set[str]) -> DictConfig:
    """The run's saved config with the allowed ``overrides`` applied (their values as Hydra
    composed them into ``composed``, so that they are typed; a group override such as
    ``logger=wandb`` takes the whole node).

    Raises:
        ResumeError: if an override would change the experiment.
    """
    cfg = saved_config(checkpoint)
    refused = [o for o in refused_overrides(overrides) if not same_as_run(cfg, composed, override_key(o))]
    if refused:
        raise refusal(refused)
    for override in overrides:
        key = override_key(override)
        if key in groups:
            cfg[key] = OmegaConf.to_container(composed[key], resolve=True)
        else:
            OmegaConf.update(cfg, key, OmegaConf.select(composed, key), merge=False)
    cfg.resume = str(checkpoint)
    return cfg


def dropped_record(checkpoint: Path, cfg: DictConfig) -> ResumeError | None:
    """The refusal of going on from ``checkpoint`` with ``cfg``'s loggers where they would stop
    the run's own record: the ``csv`` backend writes ``metrics/``, which the report and the plots
    read, and without the part trained from here they would show the run ending where it went
    on. None when ``cfg`` keeps it."""
    if "csv" in saved_config(checkpoint).logger.backends and "csv" not in cfg.logger.backends:
        return ResumeError(
            f"{run_dir_of(checkpoint)} cannot go on with logger.backends={list(cfg.logger.backends)}: that stops "
            "its csv record (metrics/, which report and plot read); give a logger that keeps it (logger=csv, "
            "tensorboard or wandb)"
        )
    return None


def _leaves(cfg: DictConfig) -> dict[str, object]:
    flat: dict[str, object] = {}

    def walk(node, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}.{key}" if prefix else str(key))
        else:
            flat[prefix] = node

    walk(OmegaConf.to_container(cfg, resolve=True), "")
    return flat


# Names for figures and logs, not settings: sessions given inline are saved under a name made of
# them (sacpipe.schedule.inline_name) while the job's composed config keeps its option's.
LABELS = ("schedule.name",)


def changed_keys(saved: DictConfig, composed: DictConfig) -> list[str]:
    """The experiment-defining keys whose values differ between two configs."""
    old, new = _leaves(saved), _leaves(composed)
    keys = sorted(set(old) | set(new))
    return [
        f"{k} (was {old.get(k)!r}, now {new.get(k)!r})"
        for k in keys
        if defines_experiment(k) and k not in LABELS and old.get(k) != new.get(k)
    ]


def another_config(run_dir: Path, what: str) -> ResumeError:
    """The refusal of a sweep job whose folder holds a run of another config (another sweep's)."""
    return ResumeError(f"the run in {run_dir} was started with another config: {what}")


def sweep_job_checkpoint(run_dir: Path, composed: DictConfig) -> Path | None:
    """For a sweep job: the checkpoint to continue its run from, or None to start it.

    None when the folder holds no run yet, and when it holds a run that left no checkpoint
    (stopped or failed before its first one: a second signal, a kill -9, a node lost, a preemption
    while it was set up), which no resume can continue: that run's files are moved to
    ``RUN/set-aside/<time>`` (:func:`sacpipe.rundir.set_aside`) and the job starts again, as a
    requeued SLURM job, a retried Ray task or the sweep's command run again expects.

    Raises:
        ResumeError: if the job's config now differs from the run's in an experiment key, or the
            run that left no checkpoint does not say its config.
        CheckpointLoadError: if the folder's checkpoints are all damaged, or gone from a run whose
            summary says it had some (a completed run is never trained again over itself).
    """
    folder = run_dir / CHECKPOINT_DIR
    if (folder.exists() or folder.is_symlink()) and not folder.is_dir():
        raise CheckpointLoadError(f"{folder} is not a folder here (a link that does not resolve, or a file)")
    if checkpoints_in(folder):
        checkpoint = find_checkpoint(run_dir)  # the newest that verifies; damaged newer ones are named
        changed = changed_keys(saved_config(checkpoint), composed)
        if changed:
            raise another_config(run_dir, "; ".join(changed[:5]))
        return checkpoint
    try:
        summary = read_summary(run_dir) if (run_dir / SUMMARY_FILE).is_file() else {}
    except RunFileError:  # cut short: it cannot say more than the files do
        summary = {}
    if summary.get("status") == "completed" or summary.get("last_checkpoint"):
        raise CheckpointLoadError(
            f"{run_dir} holds a run ({summary.get('status')} at env step {summary.get('env_steps')}) whose "
            "checkpoints are gone: nothing to continue from, and it is not trained again over itself; move it "
            "away to run this job from the start"
        )
    written = [name for name in (*RUN_RECORDS, HYDRA_DIR) if (run_dir / name).exists() or (run_dir / name).is_symlink()]
    if not set(written) - {SUMMARY_FILE, HYDRA_DIR} and summary.get("env_steps", 0) == 0:
        (run_dir / SUMMARY_FILE).unlink(missing_ok=True)  # never trained: a job refused by validation
        return None
    changed = changed_keys(stopped_config(run_dir), composed)
    if changed:
        raise another_config(run_dir, "; ".join(changed[:5]))
    aside = set_aside(run_dir, written)
    print(
        f"sacpipe: {run_dir} held a run that left no checkpoint, so nothing to resume: the job starts again, "
        f"and what that run wrote ({', '.join(written)}) is set aside in {aside}",
        file=sys.stderr,
    )
    return None


def stopped_config(run_dir: Path) -> DictConfig:
    """The config of a run that left no checkpoint: its ``config.yaml``, or where that was not
    written (a kill while the run was built) or is cut short, its job's Hydra record.

    Raises:
        ResumeError: if neither can be read.
    """
    for folder in (run_dir, run_dir / HYDRA_DIR):  # RUN/config.yaml, RUN/.hydra/config.yaml
        try:
            saved = read_config(folder)
        except RunFileError:  # cut short, or unreadable
            continue
        if saved:
            try:
                return with_schema_defaults(saved)
            except ConfigError as err:
                raise another_config(run_dir, str(err)) from None
    raise ResumeError(
        f"{run_dir} holds a run that left no checkpoint, and neither {CONFIG_FILE} nor {HYDRA_DIR}/{CONFIG_FILE} "
        "says its config: it is not set aside for this job; remove the folder to run the job from the start"
    )


def finished(run_dir: Path, cfg: DictConfig) -> dict | None:
    """The run's summary if it has nothing left to do under ``cfg`` (it completed
    ``total_steps``, or reached ``eval.target_return``), else None."""
    try:
        summary = read_summary(run_dir)
    except RunFileError:  # cut short or edited: the checkpoint says where the run is
        print(f"sacpipe: {run_dir / SUMMARY_FILE} is damaged; it is written again when this run stops", file=sys.stderr)
        return None
    if summary.get("status") != "completed":
        return None
    from sacpipe.evaluation import reached_target

    if summary.get("env_steps", 0) >= cfg.total_steps or reached_target(cfg, summary.get("best_eval_return")):
        return summary
    return None
