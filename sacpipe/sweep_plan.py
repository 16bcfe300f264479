"""A sweep's jobs, composed and checked whole before the first one runs, and the dry run that lists them.

Hydra's basic sweeper composes each batch of jobs as it launches it, after it has written the sweep's
folder, so a value that validation refuses fails its own job only, and the jobs before it have
trained by then (on a cluster, hours in). :class:`hydra_plugins.sacpipe_sweeps.sweeper.SacpipeSweeper`
calls :func:`plan_sweep` first: every job's config composed as its launcher will compose it and
validated as its run will validate it, its folder named, and no two jobs given one folder; the first
job refused stops the sweep in one line, naming the job, before anything is written.
"""

from __future__ import annotations

import json
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from sacpipe.cli import composition_error
from sacpipe.config import Config, ConfigError
from sacpipe.messages import plural
from sacpipe.rundir import CHECKPOINT_DIR, SUMMARY_FILE
from sacpipe.sweep import SweepRefused
from sacpipe.validation import validate


@dataclass(frozen=True)
class Job:
    """One job of a sweep: its number, its overrides (the swept values) and its run folder."""

    number: int
    overrides: tuple[str, ...]  # the job's swept values (its other overrides are every job's)
    folder: Path

    def state(self) -> str:
        """What the job will do with its folder: start a run, continue one, or skip a finished one."""
        summary_file, checkpoints = self.folder / SUMMARY_FILE, self.folder / CHECKPOINT_DIR
        if not summary_file.is_file():
            return "continues its run" if checkpoints.is_dir() else "new run"
        try:
            summary = json.loads(summary_file.read_text())
        except (OSError, ValueError):
            return "holds a run whose summary.json does not read"
        status, steps = summary.get("status"), summary.get("env_steps")
        if status == "completed":
            return f"holds a run completed at env step {steps}: skipped unless total_steps is larger"
        return f"continues its run ({status} at env step {steps})"


def job_line(job: Job, count: int) -> str:
    return f"sweep job #{job.number} of {count} ({' '.join(map(shlex.quote, job.overrides)) or 'no overrides'})"


def job_config(composed: DictConfig) -> DictConfig:
    """A job's config as its task function gets it: the composed config without its ``hydra`` node."""
    cfg = composed.copy()
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return cfg


def swept_part(overrides: list[str], swept: set[str]) -> tuple[str, ...]:
    """The overrides of a job that set a swept key (``swept``: the keys, as typed)."""
    return tuple(o for o in overrides if o.partition("=")[0] in swept)


def plan_sweep(config_loader: Any, master: DictConfig, jobs: list[list[str]], swept: set[str]) -> list[Job]:
    """Every job of a sweep (``jobs``: each one's overrides, in launch order; ``swept``: the keys
    swept), composed with ``config_loader`` from the sweep's ``master`` config and validated.

    Raises:
        SweepRefused: naming the first job whose config Hydra refuses or validation refuses, or two
            jobs that would share a folder; nothing has been written then.
    """
    planned: list[Job] = []
    folders: dict[Path, Job] = {}
    for number, overrides in enumerate(jobs):
        pending = Job(number, swept_part(overrides, swept), Path())
        try:
            composed = config_loader.load_sweep_config(master_config=master, sweep_overrides=list(overrides))
            validate(job_config(composed))
        except ConfigError as err:
            raise SweepRefused(f"{job_line(pending, len(jobs))}: {err}; no job was run") from None
        except Exception as err:
            line = composition_error(err, Config, list(overrides))
            if line is None:
                raise
            raise SweepRefused(f"{job_line(pending, len(jobs))}: {line}; no job was run") from None
        sweep = composed.hydra.sweep
        job = Job(number, pending.overrides, Path(str(sweep.dir)) / str(sweep.subdir))
        if job.folder in folders:
            raise SweepRefused(
                f"{job_line(folders[job.folder], len(jobs))} and #{number} ({' '.join(job.overrides)}) would share the "
                f"folder {job.folder} (a key they differ in is no part of a job's folder name): run one sweep per "
                "value, each with its own hydra.sweep.dir; no job was run"
            )
        folders[job.folder] = job
        planned.append(job)
    return planned


def dry_run_lines(jobs: list[Job], sweep_dir: str, given_dir: bool) -> list[str]:
    """What ``--dry-run`` prints: the sweep's folder, then each job, its overrides, folder and state."""
    when = "" if given_dir else " (its time is now's: give hydra.sweep.dir= to run the sweep in these folders)"
    lines = [f"sacpipe: dry run, nothing run or written: {plural(len(jobs), 'job')} in {sweep_dir}{when}"]
    for job in jobs:
        lines.append(f"  #{job.number}  {' '.join(job.overrides) or '(no overrides)'}")
        lines.append(f"      {job.folder}: {job.state()}")
    return lines


def given_folder(hydra_cfg: DictConfig, key: str) -> bool:
    """Whether ``key`` (``hydra.sweep.dir``, ``hydra.run.dir``) was given, not left at its default,
    which is named after the time."""
    overrides = OmegaConf.to_container(hydra_cfg.overrides.hydra)
    return any(str(o).partition("=")[0] == key for o in overrides)
