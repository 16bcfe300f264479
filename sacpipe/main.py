"""Train SAC: ``python -m sacpipe.main env=halfcheetah alpha=auto``.

The config is composed by Hydra from ``conf/`` and validated before anything is built; a bad
value exits with status 2 and one line naming the key, the value and what is allowed.

In a sweep (``--multirun``, or a ``+sweeps=NAME`` file from ``sweeps/``), each job is one run
directory ``SWEEP_DIR/<setting>/seed<N>``; a job that fails records its error in its own
``summary.json`` (status ``"failed"``) and the sweep goes on with the others. Under
``hydra/launcher=joblib`` each job gets ``cores // parallel jobs`` torch threads unless
``threads`` is set, so that parallel jobs do not oversubscribe the cores.
"""

from __future__ import annotations

import os
import sys
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from sacpipe.cli import fail
from sacpipe.config import ConfigError, register_configs, validate

register_configs()


def parallel_jobs(hydra_cfg) -> int:
    """How many jobs the launcher runs at once (1 unless it is joblib's)."""
    launcher = hydra_cfg.launcher
    if "n_jobs" not in launcher:
        return 1
    cores = os.cpu_count() or 1
    n_jobs = launcher.n_jobs
    return max(1, cores + 1 + n_jobs if n_jobs < 0 else n_jobs)  # joblib: -1 = all cores


def prepare_sweep_job(cfg: DictConfig, hydra_cfg) -> None:
    """Per-job settings of a sweep: torch threads under joblib, the wandb group (the setting)."""
    jobs = parallel_jobs(hydra_cfg)
    if cfg.threads is None and jobs > 1:
        cfg.threads = max(1, (os.cpu_count() or 1) // jobs)
    if cfg.logger.group is None:  # SWEEP/<setting>/seed<N>, or SWEEP/trial<N> (Optuna)
        job = Path(hydra_cfg.sweep.subdir)
        setting = job.parent if job.parent != Path(".") else job
        cfg.logger.group = f"{Path(hydra_cfg.sweep.dir).name}/{setting}"


def record_failure(run_dir: Path, cfg: DictConfig, err: BaseException) -> None:
    """A failed sweep job leaves its error in summary.json (the trainer writes one if it got that far)."""
    from sacpipe.trainer import SUMMARY_FILE, write_json

    summary_path = run_dir / SUMMARY_FILE
    if not summary_path.exists():
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json(
            summary_path,
            {"status": "failed", "error": f"{type(err).__name__}: {err}", "seed": cfg.seed, "env_steps": 0},
        )
    print(f"sacpipe: job in {run_dir} failed: {type(err).__name__}: {err}", file=sys.stderr)
    traceback.print_exc(file=sys.stderr)


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    """Train one config; returns the final deterministic eval return (for sweepers)."""
    from sacpipe.envs import EnvError
    from sacpipe.trainer import RunDirError, train

    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    if multirun:
        prepare_sweep_job(cfg, hydra_cfg)
    try:
        validate(cfg)
        summary = train(cfg, run_dir)
    except Exception as err:
        if multirun:  # one failing job must not stop the sweep
            record_failure(run_dir, cfg, err)
            return None
        if isinstance(err, ConfigError):
            fail(f"invalid config: {err}")
        if isinstance(err, (EnvError, RunDirError)):
            fail(str(err))
        raise
    if summary["status"] == "interrupted":  # stops a sweep too
        print(f"sacpipe: interrupted at {summary['env_steps']} env steps (checkpoint written)", file=sys.stderr)
        sys.exit(130)
    return summary["final_eval_return"]


if __name__ == "__main__":
    main()
