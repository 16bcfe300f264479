"""Train SAC: ``python -m sacpipe.main env=halfcheetah alpha=auto`` (the defaults: 1M env steps, hours on a CPU;
``experiment=halfcheetah`` is the same SAC to 300k).

The config is composed by Hydra from ``conf/`` and validated before anything is built; a bad
value exits with status 2 and one line naming the key, the value and what is allowed.

``resume=RUN_DIR`` continues a stopped run from its newest complete checkpoint with the config it
was started with (:mod:`sacpipe.resume`).

In a sweep (``--multirun``, or a ``+sweeps=NAME`` file from ``sweeps/``), each job is one run
directory ``SWEEP_DIR/<setting>/seed<N>``; a job that fails records its error in its own
``summary.json`` (status ``"failed"``) and the sweep goes on with the others. A job whose folder
already holds a run continues it (a rerun with the same ``hydra.sweep.dir``, or a SLURM job that
submitit requeues) and a finished one is not run again. Under
``hydra/launcher=joblib`` each job gets ``cores // parallel jobs`` torch threads unless
``threads`` is set, so that parallel jobs do not oversubscribe the cores.
"""

from __future__ import annotations

import logging
import os
import shlex
import sys
import traceback
from contextlib import ExitStack
from pathlib import Path
from typing import NoReturn

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from sacpipe.cli import command, hydra_cli
from sacpipe.config import ConfigError
from sacpipe.messages import mujoco_gl_error
from sacpipe.rundir import HYDRA_DIR, SET_ASIDE
from sacpipe.schemas import register_configs
from sacpipe.signals import exit_with, fail, interrupts_kept, stop_signals
from sacpipe.sweep import (
    SweepStopped,
    basic_sweeper,
    note_job,
    parallel_jobs,
    parallel_sweep,
    restore_run_folder,
    stop_sweep,
    sweep_again,
    sweep_stopped,
    untouched,
)
from sacpipe.validation import validate

register_configs()
# A log line that cannot reach main.log (a full disk) must not print logging's own traceback: the
# terminal still shows it, and the error that stopped the run is told in one line.
logging.raiseExceptions = False


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity (a ``taskset``, a SLURM allocation),
    where the platform has one (Linux), else every core."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def auto_threads(cores: int | None = None, load: float | None = None) -> int:
    """``threads=null``: one torch thread per core that other work leaves idle (the 1-minute load
    average, counted in whole processes, at the start), at least one.

    Measured on 2 cores (docs/BENCHMARKS.md): 2 threads train HalfCheetah ~1.3x faster than 1 alone,
    but ~10x slower beside one CPU-bound process (their threads wait for each other), where 1
    thread keeps its speed.
    """
    cores = cores or usable_cores()
    load = os.getloadavg()[0] if load is None else load
    return max(1, cores - min(cores, round(load)))


def oversubscribed(threads: int) -> str | None:
    """The line that says ``threads=N`` is more torch threads than this process may run on at once
    (its CPU affinity: a ``taskset``, a SLURM allocation); None when it is not."""
    cores = usable_cores()
    if threads <= cores:
        return None
    return (
        f"sacpipe: threads={threads} is more torch threads than this process's {cores} cores, where they "
        "wait for each other; threads=null picks one per idle core"
    )


def prepare_sweep_job(cfg: DictConfig, hydra_cfg) -> None:
    """Per-job settings of a sweep: torch threads under joblib, the wandb group (the setting)."""
    jobs = parallel_jobs(hydra_cfg)
    if cfg.threads is None and jobs > 1:
        cfg.threads = max(1, usable_cores() // jobs)
    if cfg.logger.group is None:  # SWEEP/<setting>/seed<N>, or SWEEP/trial<N> (Optuna)
        job = Path(hydra_cfg.sweep.subdir)
        setting = job.parent if job.parent != Path(".") else job
        cfg.logger.group = f"{Path(hydra_cfg.sweep.dir).name}/{setting}"


def ignore_stop_signals() -> None:
    """A stopped run's process is on its way out: more signals of a storm must not kill it with
    the default handler before it tells its last line and exits with its own status."""
    import signal

    for signum in stop_signals():
        signal.signal(signum, signal.SIG_IGN)


def record_failure(run_dir: Path, cfg: DictConfig, err: BaseException) -> None:
    """A failed sweep job (it held its folder) leaves its error in summary.json (the trainer
    writes one if it got that far), and tells the sweep (:func:`sacpipe.sweep.note_job`)."""
    from sacpipe.rundir import SUMMARY_FILE, write_json

    summary_path = run_dir / SUMMARY_FILE
    try:
        if not summary_path.exists():
            run_dir.mkdir(parents=True, exist_ok=True)
            write_json(
                summary_path,
                {"status": "failed", "error": f"{type(err).__name__}: {err}", "seed": cfg.seed, "env_steps": 0},
            )
    except OSError as write_err:  # a full disk: the error that failed the job is still the one told
        print(f"sacpipe: could not write {summary_path}: {write_err.strerror or write_err}", file=sys.stderr)
    known = isinstance(err, (ConfigError, OSError, ValueError)) and not isinstance(err, NotImplementedError)
    print(
        f"sacpipe: job in {run_dir} failed: {err}"
        if known
        else f"sacpipe: job in {run_dir} failed: {type(err).__name__}: {err}",
        file=sys.stderr,
    )
    if not known:  # an unforeseen error: its traceback is what a bug report needs
        traceback.print_exc(file=sys.stderr)
    note_job("failed", run_dir, str(err))


def refuse_job(run_dir: Path, err: BaseException) -> None:
    """A sweep job refused before it owned its folder (another process trains there, or the run
    there has another config): it changes nothing there, says so in one line, and tells the sweep."""
    print(f"sacpipe: job in {run_dir} refused, nothing there changed: {err}", file=sys.stderr)
    note_job("refused", run_dir, str(err))


def plan_run(cfg: DictConfig, hydra_cfg, multirun: bool, held: ExitStack) -> tuple[DictConfig, Path, Path | None]:
    """``(config, run directory, checkpoint to resume from or None)`` for this invocation.

    A resume or a sweep job continuing its run takes the run's lock (into ``held``) before it
    reads anything there, so that a second process is refused and changes nothing.
    """
    from sacpipe.resume import ResumeError, resume_target, resumed_config, sweep_job_checkpoint
    from sacpipe.rundir import CHECKPOINT_DIR, SUMMARY_FILE, RunLock, run_dir_of

    run_dir = Path(hydra_cfg.runtime.output_dir)
    if cfg.resume is not None and not str(cfg.resume).strip():  # a script's resume=$RUN with RUN unset
        raise ResumeError(
            "resume= names no run: give resume=RUN (a run's folder or one of its checkpoints), "
            "or leave resume out for a new run"
        )
    if multirun:
        held.enter_context(RunLock(run_dir))
        return cfg, run_dir, sweep_job_checkpoint(run_dir, cfg)
    if not cfg.resume:
        return cfg, run_dir, None
    run_dir = run_dir_of(cfg.resume)
    if RunLock.held(run_dir):  # a live run, before its first checkpoint too: refused as in use, naming its pid
        held.enter_context(RunLock(run_dir))
    if not ((run_dir / CHECKPOINT_DIR).is_dir() or (run_dir / SUMMARY_FILE).is_file()):
        raise ResumeError(f"resume={cfg.resume}: no sacpipe run at {run_dir} (no checkpoints/ or summary.json)")
    held.enter_context(RunLock(run_dir))
    run_dir, checkpoint = resume_target(cfg.resume)
    overrides = [o for o in hydra_cfg.overrides.task if not o.startswith("resume=")]
    groups = set(hydra_cfg.runtime.choices)
    return resumed_config(checkpoint, cfg, overrides, groups), run_dir, checkpoint


def write_hydra_record(composed: DictConfig, hydra_cfg) -> None:
    """This command's ``.hydra/`` record in its output folder, as Hydra writes it (config, hydra, overrides)."""
    from hydra.core.utils import _save_config

    folder = Path(hydra_cfg.runtime.output_dir) / HYDRA_DIR
    _save_config(composed, "config.yaml", folder)
    _save_config(OmegaConf.create({"hydra": OmegaConf.to_container(hydra_cfg)}), "hydra.yaml", folder)
    _save_config(OmegaConf.create(list(hydra_cfg.overrides.task)), "overrides.yaml", folder)


def start_over(run_dir: Path, hydra_cfg) -> str:
    """How to start again a run stopped before its first checkpoint: it cannot be resumed; a sweep
    job starts it again, its files set aside (:func:`sacpipe.resume.sweep_job_checkpoint`)."""
    if hydra_cfg.mode == RunMode.MULTIRUN:
        return f"{sweep_again(hydra_cfg.sweep.dir)}: this job starts again, what it wrote set aside"
    return f"start it again with a new hydra.run.dir, or remove {shlex.quote(str(run_dir))} and start it there"


def continue_with(run_dir: Path, hydra_cfg) -> str:
    """The command that continues a stopped run (for a sweep job: also how to continue the sweep)."""
    command = "continue with: python -m sacpipe.main " + shlex.quote(f"resume={run_dir}")
    if hydra_cfg.mode == RunMode.MULTIRUN:
        command += f" (the whole sweep: {sweep_again(hydra_cfg.sweep.dir)})"
    return command


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    """Train one config; returns the final deterministic eval return (for sweepers)."""
    if parallel_sweep() is None:
        return train_job(cfg)
    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    launches_again = not basic_sweeper(hydra_cfg.sweeper._target_)  # (sacpipe.sweep.SweepStopped)
    if sweep_stopped():  # joblib hands out the jobs it had queued: none starts once the sweep stops
        print(f"sacpipe: job in {run_dir} not started: the sweep stopped", file=sys.stderr)
        note_job("not started", run_dir, "the sweep stopped")
        if launches_again:
            raise SweepStopped(run_dir)
        return None
    try:
        return train_job(cfg)
    except SystemExit:  # a stopped job has said how it ended; in joblib's worker an exit would end its sweep's
        stop_sweep()  # other jobs with it, at once: they stop with a checkpoint instead, as a sweep stops
        note_job("interrupted", run_dir, "stopped")
        if launches_again:
            raise SweepStopped(run_dir) from None
        return None


def train_job(cfg: DictConfig) -> float | None:
    """:func:`main`'s work: train one config (one run, or one job of a sweep)."""
    from sacpipe.rundir import RunDirError

    try:  # MuJoCo checks MUJOCO_GL as TorchRL first imports it
        from sacpipe.resume import ResumeError
        from sacpipe.trainer import start
    except RuntimeError as err:
        if (line := mujoco_gl_error(err)) is None:
            raise
        restore_run_folder()  # nothing of a run was made: the folder as it was
        fail(line)
    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    if not multirun and hydra_cfg.sweeper.get("dry_run"):
        try:
            return dry_run(cfg, hydra_cfg)
        except ConfigError as err:
            fail(f"invalid config: {err}")
    composed = cfg.copy()
    if multirun:
        prepare_sweep_job(cfg, hydra_cfg)
    trainer, checkpoint, summary = None, None, None
    owned = not multirun  # a sweep job owns its folder once it holds the lock and the config matches
    try:
        with ExitStack() as held, interrupts_kept():
            try:
                cfg, run_dir, checkpoint = plan_run(cfg, hydra_cfg, multirun, held)
            except (RunDirError, ResumeError) as err:
                if multirun:  # another process's run, or a run of another config: not this job's
                    refuse_job(run_dir, err)
                    return None
                raise
            owned = True
            ready, result = ready_to_train(cfg, composed, hydra_cfg, run_dir, checkpoint, held)
            if not ready:
                return result
            trainer = start(cfg, run_dir, resume_from=checkpoint)
            if result is not None:  # the threads it chose
                print(result, file=sys.stderr)
            if not multirun:
                write_hydra_record(composed, hydra_cfg)
            summary = trainer.run()
    except KeyboardInterrupt:  # before the run's own handler took the signals, or a second signal
        ignore_stop_signals()  # this process is on its way out (a sweep's too)
        interrupted_job(summary, trainer, checkpoint, run_dir, hydra_cfg)  # ends the command, but one run's end
    except Exception as err:
        if multirun:  # one failing job must not stop the sweep
            if owned:
                record_failure(run_dir, cfg, err)
            else:
                refuse_job(run_dir, err)
            return None
        if trainer is None:  # refused before training: the run folder stays as it was
            restore_run_folder()
        failed_job(err, run_dir)
    if multirun and summary["status"] == "completed":
        note_job("completed", run_dir, "")
    if summary["status"] == "interrupted":  # stops a sweep too
        ignore_stop_signals()
        stopped = f"interrupted at {summary['env_steps']} env steps (checkpoint written)"
        # logged, so that main.log has it too: a closed terminal (SIGHUP) shows nothing
        logging.getLogger("sacpipe.main").info(f"{stopped}; {continue_with(run_dir, hydra_cfg)}")
        exit_with(130)
    return summary["final_eval_return"]


def ready_to_train(
    cfg: DictConfig, composed: DictConfig, hydra_cfg, run_dir: Path, checkpoint: Path | None, held: ExitStack
) -> tuple[bool, float | None]:
    """The last steps before a run trains: its config validated, a resume of a finished run or one
    that would drop its record refused, the lock of a new run taken, its torch threads resolved and
    the key checked. ``(True, the line about its threads or None)`` to train; ``(False, value)`` for a
    job that ends here."""
    from sacpipe.integrity import check_key, checkpoint_step
    from sacpipe.resume import dropped_record, finished
    from sacpipe.rundir import RunLock

    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    if any(o.split("=")[0].lstrip("+").startswith("schedule.sessions") for o in hydra_cfg.overrides.task):
        from sacpipe.schedule import inline_name

        cfg.schedule.name = inline_name(cfg.schedule)  # not the name of the option they replaced
    if multirun and checkpoint is None:
        write_hydra_record(composed, hydra_cfg)  # a new job's setting, read by the report even if it fails
    validate(cfg)
    if checkpoint is not None:
        done = finished(run_dir, cfg)
        if done is not None:
            print(
                f"sacpipe: {run_dir} already completed {done['env_steps']} env steps "
                "(give a larger total_steps, or a higher eval.target_return, to train further)",
                file=sys.stderr,
            )
            restore_run_folder()
            if multirun:
                note_job("already completed", run_dir, "")
            return False, done.get("final_eval_return")
        if (at := checkpoint_step(checkpoint)) >= cfg.total_steps:  # a stopped run, asked for fewer steps
            print(
                f"sacpipe: {run_dir} is already at env step {at} (its checkpoint), past total_steps="
                f"{cfg.total_steps}: nothing to train (give a larger total_steps to train further)",
                file=sys.stderr,
            )
            restore_run_folder()
            return False, None
        if refused := dropped_record(checkpoint, cfg):  # not for a run with nothing left to write
            if multirun:
                refuse_job(run_dir, refused)
                return False, None
            raise refused
    elif not multirun:
        held.enter_context(RunLock(run_dir))
    note = resolve_threads(cfg)
    check_key()  # a key that cannot sign is found now, not at the first checkpoint
    return True, note


def resolve_threads(cfg: DictConfig) -> str | None:
    """``threads=null`` resolved (once, and saved with the run, so that a resume uses the same), and the
    line that says what it chose beside other work, or that ``threads=N`` oversubscribes the cores; the
    line is told once the run is accepted (not for a command then refused)."""
    if cfg.threads is not None:
        return oversubscribed(cfg.threads)
    cfg.threads = auto_threads()
    if cfg.threads < (cores := usable_cores()):
        return (
            f"sacpipe: threads={cfg.threads}: other work keeps {cores - cfg.threads} of {cores} cores busy "
            f"(load average {os.getloadavg()[0]:.1f}); set threads=N to choose"
        )
    return None


def interrupted_job(summary: dict | None, trainer, checkpoint: Path | None, run_dir: Path, hydra_cfg) -> None:
    """A Ctrl-C before the run's own handler took the signals, or a second signal: one line that
    says what is left and how to go on, status 130; returns only for one run whose end stands."""
    from sacpipe.integrity import checkpoint_step
    from sacpipe.rundir import holds_run

    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    if summary is not None:  # the run had ended, and said how, as its lock was let go
        if multirun:  # the Ctrl-C was meant for the sweep: it stops here
            fail(
                f"interrupted as the job in {run_dir} ended ({summary['status']} at {summary['env_steps']} "
                f"env steps): the sweep stopped; to go on, {sweep_again(hydra_cfg.sweep.dir)}",
                code=130,
            )
        return  # one run: its end stands
    if trainer is None or not trainer.started:
        restored = restore_run_folder()
        if checkpoint is not None:  # a resume: its checkpoints are as they were
            fail(f"interrupted before training started; {continue_with(run_dir, hydra_cfg)}", code=130)
        if not holds_run(run_dir):
            aside = SET_ASIDE.get(run_dir)  # a sweep job's run that left no checkpoint, moved out of the way
            said = untouched(restored) if aside is None else f"the stopped run's files are set aside in {aside}"
            stopped = f"; the sweep stopped (to go on, {sweep_again(hydra_cfg.sweep.dir)})" if multirun else ""
            fail(f"interrupted before training started; {said}{stopped}", code=130)
        fail(
            f"interrupted while the run was being set up, before it trained: {start_over(run_dir, hydra_cfg)}",
            code=130,
        )
    latest = trainer.checkpoints.latest()
    if latest is None:
        fail(
            "stopped by a second signal before the first checkpoint, so there is nothing to resume: "
            + start_over(run_dir, hydra_cfg),
            code=130,
        )
    fail(
        f"stopped by a second signal without a final checkpoint; {continue_with(run_dir, hydra_cfg)} "
        f"(from {latest.name}, env step {checkpoint_step(latest)})",
        code=130,
    )


def failed_job(err: Exception, run_dir: Path) -> NoReturn:
    """One run that failed or was refused: one line, status 2 for what the user gave, 1 for a run
    that failed; anything else is raised as it is (a bug: its traceback is what to report)."""
    from sacpipe.checkpoint import CheckpointLoadError, CheckpointWriteError
    from sacpipe.envs import EnvError
    from sacpipe.resume import ResumeError
    from sacpipe.rundir import RunDirError
    from sacpipe.trainer import DivergenceError, RunWriteError

    if isinstance(err, ConfigError):
        fail(f"invalid config: {err}")
    if isinstance(err, (EnvError, RunDirError, ResumeError, CheckpointLoadError)):
        fail(str(err))
    if isinstance(err, (DivergenceError, CheckpointWriteError, RunWriteError)):
        fail(str(err), code=1)
    if isinstance(err, OSError):  # a file the run could not write before training (a full disk)
        fail(f"cannot write {err.filename or run_dir}: {err.strerror or err}", code=1)
    raise err


def sweeps_into_one_folder(argv: list[str]) -> str | None:
    """The refusal of a sweep over a key that is no part of a job's folder name (``logger=csv,none``,
    ``total_steps=...``: conf/config.yaml's ``exclude_keys``, the seed aside): its jobs would share one
    folder, the second finding the first's run. None where every swept key names a folder of its own."""
    if not {"--multirun", "-m"} & set(argv):
        return None
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    conf = OmegaConf.load(Path(__file__).resolve().parents[1] / "conf" / "config.yaml")
    shared = set(conf.hydra.job.config.override_dirname.exclude_keys) - {"seed", "resume"}  # resume: hydra_cli
    try:
        overrides = OverridesParser.create().parse_overrides(
            [a for a in argv[1:] if "=" in a and not a.startswith("-")]
        )
    except HydraException:  # Hydra says what is wrong with it, in one line (cli.composition_error)
        return None
    for override in overrides:
        if override.is_sweep_override() and override.key_or_group.lstrip("+~") in shared:
            return (
                f"{override.input_line}: a sweep over {override.key_or_group} gives its jobs one folder (it is no "
                "part of a job's folder name): run one sweep per value, each with its own hydra.sweep.dir"
            )
    return None


DRY_RUN = "--dry-run"


def dry_run_argv(argv: list[str]) -> list[str]:
    """``--dry-run`` as the sweeper's setting (:mod:`sacpipe.sweep_plan`): a sweep lists its jobs and
    their folders, one run its folder, and nothing is trained or written."""
    if DRY_RUN not in argv:
        return argv
    if any(arg.partition("=")[0] == "hparams_search" for arg in argv):
        fail(
            f"{DRY_RUN} lists the jobs of a sweep over given values; an Optuna search (hparams_search=) picks "
            "its values as it goes, so there is no list to show"
        )
    return [arg for arg in argv if arg != DRY_RUN] + ["hydra.sweeper.dry_run=true"]


def dry_run(cfg: DictConfig, hydra_cfg) -> None:
    """One run's ``--dry-run``: its config validated and its folder named; the folder left as it was."""
    from sacpipe.rundir import run_dir_of
    from sacpipe.sweep_plan import given_folder

    restore_run_folder()
    if cfg.resume:
        said = f"resume= would continue the run in {run_dir_of(cfg.resume)}"
    else:
        validate(cfg)
        when = "" if given_folder(hydra_cfg, "hydra.run.dir") else " (its time is now's: give hydra.run.dir= to fix it)"
        said = f"one run, in {hydra_cfg.runtime.output_dir}{when}"
    print(f"sacpipe: dry run, nothing run or written: {said}", flush=True)


def run_command(argv: list[str]) -> None:
    """``python -m sacpipe.main ARGV``: a sweep refused before Hydra makes anything, else Hydra's command line."""
    from sacpipe.config import Config

    if (refused := sweeps_into_one_folder(argv)) is not None:
        fail(refused)
    argv = dry_run_argv(argv)
    hydra_cli(main, argv, Config, "sacpipe.main", "env=hopper alpha=auto total_steps=50000")


if __name__ == "__main__":
    command(lambda: run_command(sys.argv))
