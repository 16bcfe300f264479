"""The composition root and the training loop.

:class:`Trainer` builds every part from its own config node (env, networks, loss and its update,
replay buffer, collector, evaluation, logger, checkpoints) and runs a short flat loop: prefill the
buffer with a random policy, then collect a batch, store it, do ``updates_per_step`` updates per env
step, record finished episodes, evaluate and checkpoint on schedule.
"""

from __future__ import annotations

import logging
import signal
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.checkpoint import StopOnSignal
from tqdm.contrib.logging import logging_redirect_tqdm

from sacpipe import prerun
from sacpipe.checkpoint import CheckpointWriteError, RunCheckpoints, checkpoint_step, checkpoints_in, remove_stale
from sacpipe.collection import Collection
from sacpipe.data import (
    ended_episodes,
    make_replay_buffer,
    transitions,
)
from sacpipe.device import DeviceRNGState, check_memory, prepare_process
from sacpipe.envs import episode_limit
from sacpipe.evaluation import Evaluator, reached_target
from sacpipe.loggers import RunLogger
from sacpipe.losses import make_loss, make_policy
from sacpipe.records import LossWindow, RunState, closing_line, crosses, eval_line, new_batch, summary
from sacpipe.rundir import (
    CHECKPOINT_DIR,
    CONFIG_FILE,
    RUN_ID_FILE,
    SUMMARY_FILE,
    RunDirError,
    RunLock,
    holds_run,
    read_run_id,
    write_json,
    written_whole,
)
from sacpipe.schedule import Schedule
from sacpipe.sessions import Sessions
from sacpipe.signals import interrupts_kept
from sacpipe.stopping import RunStop, RunWriteError, diverged, write_failure
from sacpipe.terminal import RunProgress
from sacpipe.update import DivergenceError, Update

log = logging.getLogger(__name__)  # Hydra's job_logging sends it to the terminal and main.log

__all__ = ["DivergenceError", "RunWriteError", "Trainer", "start", "train"]


@dataclass(frozen=True)
class LoopSettings:
    """The settings the training loop reads at every env step, read from the config once: a
    ``DictConfig`` lookup costs 15-30 µs, and a dozen of them per step were ~2% of a step at UTD 1
    (docs/BENCHMARKS.md)."""

    total_steps: int
    frames_per_batch: int
    batch_size: int
    updates_per_step: int
    eval_every: int
    logger_every: int

    @classmethod
    def of(cls, cfg: DictConfig) -> LoopSettings:
        return cls(
            cfg.total_steps,
            cfg.collector.frames_per_batch,
            cfg.buffer.batch_size,
            cfg.optim.updates_per_step,
            cfg.eval.every,
            cfg.logger.every,
        )


class Trainer:
    """SAC training of one config in one run directory.

    Args:
        cfg: the composed, validated experiment config.
        run_dir: where metrics, checkpoints and ``summary.json`` go.
        resume_from: a checkpoint of this run to continue from (``resume=RUN_DIR``).

    Everything the run depends on is checkpointed, so that a resumed run continues exactly as
    an uninterrupted one would on the same machine: the networks, targets, α and the optimizer
    (``loss``, ``optimizer``), the replay buffer's contents and cursor, every RNG (torch, numpy,
    Python; the collector's and the evaluator's envs), the episode in progress (the env's
    physics), the schedule, the counters and timers, and the running loss sums of the current
    logging window.
    """

    def __init__(self, cfg: DictConfig, run_dir: Path, resume_from: Path | None = None) -> None:
        self.cfg, self._loop = cfg, LoopSettings.of(cfg)
        self.run_dir = Path(run_dir)
        self.device = prepare_process(cfg)

        # Separate envs for prefill, collection and evaluation, each with its own seed. The
        # evaluation env hands its tensors to the actor's device; the others step on the CPU.
        self.evaluator = Evaluator(cfg.env, cfg.eval, seed=cfg.seed, device=self.device)
        obs_spec, action_spec = self.evaluator.env.observation_spec, self.evaluator.env.action_spec
        check_memory(cfg, obs_spec, action_spec, self.device)
        self.schedule = Schedule(cfg.schedule, episode_limit(cfg.env))  # a session's default: the env's episodes

        self.actor = make_policy(cfg.loss, cfg.network, obs_spec, action_spec).to(self.device)
        self.loss = make_loss(cfg.loss, cfg.alpha, cfg.network, obs_spec, action_spec, self.actor).to(self.device)
        self.updater = Update(
            self.loss,
            cfg.optim,
            cfg.alpha,
            tau=cfg.loss.get("tau"),  # a loss without targets has none
            device=self.device,
            compile=cfg.compile,
            mode=cfg.compile_mode,
            cudagraphs=cfg.cudagraphs,
            grad_norms=cfg.loss.diagnostics,  # each network's gradient norm, logged with the losses
        )
        self.buffer = make_replay_buffer(cfg.buffer, self.device)
        self.collection = Collection(cfg, self.actor, self.buffer, self.device)

        self.run_name = f"{cfg.env.name}_{cfg.loss.name}_{cfg.alpha.mode}_seed{cfg.seed}"
        self._facts = {  # what summary.json says of the run besides its counters
            "run_name": self.run_name,
            "env_id": cfg.env.id,
            "eval_episode_steps": self.evaluator.max_steps,
            "sessions": len(self.schedule.sessions),
            "device": str(self.device),
            "seed": cfg.seed,
        }
        resolved = OmegaConf.to_container(cfg, resolve=True)
        self.state = RunState()
        self.losses = LossWindow(self.device)
        self._stop: StopOnSignal | None = None  # run()'s, while it runs
        self._since: tuple[int, float] | None = None  # (env steps, training seconds) as run() began
        self.checkpoints = RunCheckpoints(
            {
                "loss": self.loss,
                "actor": self.actor,
                "optimizer": self.updater.optimizer,
                "run_state": self.state,
                "schedule": self.schedule,
                "config": resolved,
                "replay_buffer": self.buffer,
                "collector": self.collection,
                "eval_env": self.evaluator,
                "loss_window": self.losses,
                "rng": DeviceRNGState(),
            },
            self.run_dir / CHECKPOINT_DIR,
            every=cfg.checkpoint.every,
            keep_last=cfg.checkpoint.keep_last,
        )
        self.resumed_from = resume_from
        if resume_from is not None:
            self.checkpoints.restore_from(resume_from, map_location=self.device)
            self.state.resumes += 1
            if not reached_target(cfg, self.state.best_eval_return):  # a new (higher) target: train on
                self.state.target_reached_at = None
        if self.state.run_id is None:  # a new run, or one an older sacpipe started
            self.state.run_id = read_run_id(self.run_dir) or uuid.uuid4().hex
        if "wandb" in cfg.logger.backends and self.state.wandb_id is None:
            self.state.wandb_id = uuid.uuid4().hex[:12]
        self.logger = RunLogger(
            cfg.logger,
            self.run_dir,
            self.run_name,
            resolved,
            run_id=self.state.wandb_id,
            resume_step=None if resume_from is None else checkpoint_step(resume_from),
        )
        self.sessions = Sessions(self.schedule, self.collection, self.updater, self.logger, self.state, self.losses)

    @property
    def _timers(self) -> dict[str, float]:
        return self.state.timers

    # ------------------------------------------------------------------ steps of the loop

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """The run's next gradient step (:class:`~sacpipe.update.Update`); a divergence names where it happened."""
        try:
            return self.updater(batch, self.state.updates)
        except DivergenceError as err:
            raise DivergenceError(self._diverged(str(err))) from None

    def _diverged(self, what: str) -> str:
        return diverged(what, self.state.env_steps, self.state.updates, self.checkpoints.latest())

    def save_checkpoint(self, *, force: bool = False) -> None:
        """A checkpoint at the current env step: every ``checkpoint.every`` steps, or now (``force``);
        never one whose networks, targets or α hold NaN or inf."""
        step = self.state.env_steps
        if not force and not self.checkpoints.due(step):
            return
        try:
            self.updater.check_parameters()
        except DivergenceError as err:
            raise DivergenceError(self._diverged(str(err))) from None
        self._timers["wall"] = self._wall_before + time.perf_counter() - self._start
        self.checkpoints.save(step)

    def _flush_losses(self, step: int, sps: float, ups: float) -> None:
        metrics = {"time/env_steps_per_s": sps, "time/updates_per_s": ups}
        metrics.update(self.losses.flush())
        self.logger.log(metrics, step)

    @property
    def started(self) -> bool:
        """Whether :meth:`run` has begun: from then on it handles the stop signals itself."""
        return self._stop is not None

    def _stopping(self) -> bool:
        """Whether a stop signal has come (asked inside long phases: evaluation)."""
        return self._stop is not None and self._stop.requested

    def evaluate(self) -> float | None:
        """Deterministic evaluation on the dedicated env; logs and remembers the mean return.
        None when a stop cut it short: nothing of it is then recorded."""
        start = time.perf_counter()
        result = self.evaluator.returns(self.actor, self._stopping)
        if result is None:
            return None
        mean, std = result
        state = self.state
        state.record_eval(mean)
        self.logger.log({"eval/return_mean": mean, "eval/return_std": std}, state.env_steps)
        self._timers["eval"] += time.perf_counter() - start
        if reached_target(self.cfg, mean) and state.target_reached_at is None:
            state.target_reached_at = state.env_steps
        alpha = self.loss.log_alpha.detach().exp().item()
        log.info(eval_line(state, self.cfg.total_steps, mean, std, alpha, self._since))
        if self.evaluator.film_due(state.env_steps):
            self._film()
        return mean

    def _film(self) -> None:
        shot = self.evaluator.shoot(self.actor, self.state.env_steps, self.run_dir, self.logger, self._stopping)
        if shot is not None:
            line, seconds = shot
            self._timers["eval"] += seconds
            log.info(line)

    def summary(self, status: str, wall_time: float, error: str | None = None) -> dict:
        latest = self.checkpoints.latest()
        session = min(self.schedule.index, len(self.schedule.sessions) - 1)  # the last one reached
        step = checkpoint_step(latest) if latest else None
        # relative to the run folder: a copied run's summary names its own checkpoint, not the source's
        where = latest and str(latest.relative_to(self.run_dir) if latest.is_relative_to(self.run_dir) else latest)
        facts = {"session": session, "last_checkpoint": where, "last_checkpoint_step": step}
        return summary(self.state, status, wall_time, run_id=self.state.run_id, **self._facts, **facts, error=error)

    # ------------------------------------------------------------------ the loop

    def run(self) -> dict:
        """Train to ``total_steps`` env steps; returns (and writes) ``summary.json``'s content.

        SIGINT (Ctrl-C), SIGTERM (SLURM preemption) and SIGHUP (its terminal closed; unless it
        started with SIGHUP ignored, as under ``nohup``) stop the run within seconds in every phase
        (see :meth:`_train`): a checkpoint is written that ``resume=`` continues exactly, and the
        summary says ``"interrupted"``; a second signal stops at once, without a checkpoint. Under submitit
        (whose handler owns SIGUSR2, its preemption/timeout signal), SIGUSR2 does the same and
        then hands over to submitit's handler, which requeues the job; the requeued job resumes.
        A divergence (:class:`DivergenceError`) or a failed checkpoint write stops the run with
        status ``"failed"`` and the last complete checkpoint kept.
        """
        self._start = time.perf_counter()
        self._wall_before = self._timers["wall"]
        self._since = (self.state.env_steps, self._timers["train"])  # (eval_line)
        status, error = "failed", None
        stop, usr2 = RunStop.for_run()
        new, total = self.resumed_from is None, self.cfg.total_steps
        steps = f"for {total} env steps" if new else f"from env step {self.state.env_steps} to {total}"
        log.info(f"{'training' if new else 'continuing'} {self.run_name} {steps} in {self.run_dir}")
        # log lines printed above the progress bar, not through it
        quiet_bar = logging_redirect_tqdm([logging.getLogger("sacpipe")]) if self.cfg.progress else nullcontext()
        try:
            with stop, quiet_bar, interrupts_kept():
                self._stop = stop  # the signals are the run's from here on
                status = self._train(stop)
                film = self.evaluator.film is not None and self.evaluator.filmed_at != self.state.env_steps
                if status == "completed" and film:
                    self._film()  # the policy as it ends
                    if self.evaluator.filmed_at != self.state.env_steps:  # a stop cut it short
                        status = "interrupted"
                        log.info("stopped while filming the final video: none written (a resume films it)")
        except KeyboardInterrupt:
            status, error = "interrupted", "a second signal stopped the run without a final checkpoint"
            raise
        except OSError as exc:
            if not isinstance(exc, CheckpointWriteError):  # any other file the run writes
                exc = write_failure(exc, self.run_dir, self.checkpoints.latest())
            error = f"{type(exc).__name__}: {exc}"
            raise exc from None
        except Exception as exc:
            error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            stop.wind_down()  # signals from here on are noted, not obeyed: the summary is written whole
            try:
                result = self.summary(status, self._wall_before + time.perf_counter() - self._start, error)
                try:
                    write_json(self.run_dir / SUMMARY_FILE, result)
                except OSError as err:  # a full disk must not hide the error that stopped the run
                    print(f"sacpipe: could not write {SUMMARY_FILE}: {err.strerror or err}", file=sys.stderr)
                try:
                    self.logger.summarize(result)
                    self.close()
                except OSError as err:  # e.g. TensorBoard's writer thread re-raising ENOSPC at close
                    if error is None:  # else the error that stopped the run is the one to tell
                        print(f"sacpipe: could not close the logger: {err.strerror or err}", file=sys.stderr)
                log.info(closing_line(result, self.cfg.total_steps, self.run_dir, self.cfg.eval.get("target_return")))
            finally:
                stop.restore()
        if stop.signal_name == "SIGUSR2" and usr2 is not None:
            usr2(signal.SIGUSR2, None)  # submitit: requeue this job (it resumes from the checkpoint)
        return result

    def _train(self, stop: StopOnSignal) -> str:
        """Prefill, then batch after batch (:meth:`_batches`), then the final evaluation and checkpoint.

        A stop signal is honoured within seconds in every phase: between prefill episodes,
        between collector chunks (:func:`~sacpipe.data.collection_chunk`), between updates, and
        inside an evaluation, which is then not recorded.
        """
        cfg, state = self.cfg, self.state
        resumed = self.resumed_from is not None
        prefilling = not resumed or state.prefill_rng is not None
        for line in prerun.before_prefill(cfg, prefilling=prefilling, resumed=resumed):
            log.warning(line)  # said before the prefill runs, which may take long
        if prefilling and not self.collection.prefill(state, lambda: stop.requested):
            self.save_checkpoint(force=True)  # stopped during the prefill: resume= goes on with it
            return "interrupted"
        if prefilling and state.prefill_rng is None:
            for level, line in prerun.after_prefill(cfg, self.schedule, state):
                log.log(level, line)
        progress = RunProgress(cfg.total_steps, state.env_steps, state.final_eval_return, enabled=cfg.progress)
        remaining = cfg.total_steps - state.env_steps
        chunks = iter(())
        if remaining > 0:
            chunks = self.collection.start(remaining, self.schedule.longest_episode)  # admits every session's
            self.sessions.start(resumed=resumed)  # the session's episode length (and α)
        try:
            self._batches(stop, chunks, progress)
        finally:
            self.collection.shutdown()  # its episode in progress kept for the final checkpoint
        # No final eval for a stopped run (the resumed one does it), nor after the eval that
        # reached the target (it is the final one).
        if not stop.requested and state.target_reached_at is None:
            progress.evaluated(self.evaluate(), refresh=True)
        progress.close()
        self.save_checkpoint(force=True)
        return "interrupted" if stop.requested else "completed"

    def _batches(self, stop: StopOnSignal, chunks: Iterator[TensorDictBase], progress: RunProgress) -> None:
        """Batch after batch: collect ``collector.frames_per_batch`` env steps with the current
        policy, do ``optim.updates_per_step`` updates per step collected, record the batch's
        episodes and losses, evaluate and checkpoint on schedule. A batch a stop leaves unfinished
        is kept in the run state (``batch``: the frames collected, the episodes they ended, the
        updates left), so the resumed run finishes it as the uninterrupted run did."""
        state, loop = self.state, self._loop
        # Throughput windows count training time only (as the summary does): no eval, no I/O.
        self._window = (self._timers["train"], state.env_steps, state.updates)
        while True:
            batch = state.batch
            if batch is None:
                if stop.requested or state.env_steps >= loop.total_steps:
                    return
                batch = state.batch = new_batch(state.env_steps, loop.frames_per_batch, loop.total_steps)
            tick = time.perf_counter()
            self._collect(batch, chunks, stop, progress)
            if batch["updates_left"] is None and batch["frames"] == batch["target"]:
                # Updates follow the frames collected (a short last batch gets fewer).
                filled = len(self.buffer) >= loop.batch_size
                batch["updates_left"] = loop.updates_per_step * batch["frames"] if filled else 0
            while batch["updates_left"] and not stop.requested:
                self.losses.add(self.update(self.buffer.sample()))
                state.updates += 1
                batch["updates_left"] -= 1
            self._timers["train"] += time.perf_counter() - tick
            if batch["updates_left"] != 0:  # stopped while collecting or updating
                return
            if not batch["recorded"]:
                self._record_batch(batch, progress)
            if crosses(batch["start"], state.env_steps, loop.eval_every) and state.env_steps < loop.total_steps:
                mean = self.evaluate()
                if mean is None:  # the resumed run evaluates again
                    return
                progress.evaluated(mean)
            state.batch = None
            self.save_checkpoint()
            if self.schedule.finished or state.target_reached_at is not None:
                return

    def _collect(
        self, batch: dict, chunks: Iterator[TensorDictBase], stop: StopOnSignal, progress: RunProgress
    ) -> None:
        """The batch's env steps, chunk by chunk into the buffer, until it holds its target or a stop comes."""
        state = self.state
        while batch["frames"] < batch["target"] and not stop.requested:
            data = next(chunks)
            if data.numel() > batch["target"] - batch["frames"]:  # torchrl's last chunk may be longer
                data = data[: batch["target"] - batch["frames"]]
            self.buffer.extend(transitions(data))
            frames = data.numel()
            state.env_steps += frames
            batch["frames"] += frames
            batch["episodes"] += ended_episodes(data)
            progress.advance(frames)

    def _record_batch(self, batch: dict, progress: RunProgress) -> None:
        """The batch's finished episodes, and the losses and throughput when a record falls due in it."""
        state, end, prefill = self.state, self.state.env_steps, self.state.prefill_steps
        progress.episode(self.sessions.record(batch["episodes"]))
        if crosses(batch["start"] - prefill, end - prefill, self._loop.logger_every):
            train_time, steps, updates = self._window
            elapsed = max(self._timers["train"] - train_time, 1e-9)
            self._flush_losses(end, (end - steps) / elapsed, (state.updates - updates) / elapsed)
            self._window = (self._timers["train"], end, state.updates)
        batch["recorded"] = True

    def close(self) -> None:
        self.evaluator.close()
        self.logger.close()


def start(cfg: DictConfig, run_dir: Path, resume_from: Path | None = None) -> Trainer:
    """A :class:`Trainer` for ``cfg`` in ``run_dir``, ready to run; the caller holds the run's lock.

    Nothing in ``run_dir`` changes until the trainer is built (and, for a resume, the checkpoint
    loaded and verified): then ``config.yaml`` is written and, for a resume, what an interrupted
    save left and the checkpoints newer than the one resumed from are set aside.

    Raises:
        RunDirError: if ``run_dir`` already holds a run and this is not a resume (its metrics
            would be mixed).
    """
    run_dir = Path(run_dir)
    if resume_from is None:
        taken = holds_run(run_dir)
        if taken and not checkpoints_in(run_dir / CHECKPOINT_DIR):
            from sacpipe.resume import nothing_to_resume

            raise RunDirError(f"{nothing_to_resume(run_dir)} ({', '.join(taken)} would be mixed with the new run's)")
        if taken:
            raise RunDirError(
                f"run directory {run_dir} already holds a run ({', '.join(taken)}); "
                f"continue it with resume={run_dir}, or give a new hydra.run.dir"
            )
    else:
        print(
            f"sacpipe: resuming {run_dir} from {resume_from.name} (env step {checkpoint_step(resume_from)})",
            file=sys.stderr,
        )
    trainer = Trainer(cfg, run_dir, resume_from)
    RunLock.claim(run_dir)  # accepted: from here on the lock names this process
    if read_run_id(run_dir) is None:  # once, as the run starts (or an older sacpipe's is first resumed)
        write_json(run_dir / RUN_ID_FILE, {"run_id": trainer.state.run_id})
    with written_whole(run_dir / CONFIG_FILE) as partial:  # a resume's full disk keeps the one there
        partial.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    if resume_from is not None:
        for line in remove_stale(resume_from.parent, after_step=checkpoint_step(resume_from)):
            print(f"sacpipe: {line}", file=sys.stderr)
    return trainer


def train(cfg: DictConfig, run_dir: Path, resume_from: Path | None = None) -> dict:
    """Take the run's lock, build a :class:`Trainer` (:func:`start`) and run it to the end.

    Args:
        cfg: the validated config (for a resume: the run's own, see :mod:`sacpipe.resume`).
        run_dir: the run directory.
        resume_from: a verified checkpoint in ``run_dir`` to continue from.

    Raises:
        RunDirError: if another process holds the run, or ``run_dir`` holds a run and this is not a resume.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with RunLock(run_dir):
        return start(cfg, run_dir, resume_from).run()
