"""Sweeps as a user runs them: sweep files, the joblib launcher, failures, the report."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.types import RunMode
from omegaconf import OmegaConf

from sacpipe.report import report
from sacpipe.rundir import RunDirError, RunLock
from sacpipe.runs import NoRunsError, find_runs
from sacpipe.schemas import register_configs, setting_name

from ..conftest import CONF_DIR, ROOT, run_module, wandb_history, wandb_records

SWEEP_TINY = [
    "env=inverted_pendulum",
    "total_steps=160",
    "prefill.episodes=1",
    "prefill.steps=40",
    "buffer.batch_size=16",
    "buffer.size=1000",
    "network.hidden_sizes=[16]",
    "eval.every=80",
    "eval.episodes=1",
    "checkpoint.every=1000",
    "logger.every=40",
    "progress=false",
    "threads=1",  # the suite runs on two workers, one per core
]
SWEEP_FILES = sorted(p.stem for p in (ROOT / "sweeps").glob("*.yaml"))


def compose_hydra(overrides: list[str]):
    register_configs()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=True)


def test_the_sweeps_folder_has_the_issue_s_sweeps():
    assert {"alpha_mode", "episode_length", "prefill", "paper"} <= set(SWEEP_FILES)


@pytest.mark.parametrize("name", SWEEP_FILES)
def test_each_sweep_file_composes(name):
    cfg = compose_hydra([f"+sweeps={name}"])
    assert cfg.hydra.mode == RunMode.MULTIRUN
    params = cfg.hydra.sweeper.params
    assert "seed" in params and len(str(params.seed).split(",")) >= 3  # crossed with seeds
    assert len(params) >= 2


def test_optuna_search_and_cluster_launchers_compose():
    cfg = compose_hydra(["hparams_search=halfcheetah_optuna"])
    assert cfg.hydra.sweeper.direction == "maximize"
    assert set(cfg.hydra.sweeper.params) >= {"optim.actor_lr", "buffer.batch_size", "loss.tau", "alpha.target_entropy"}
    slurm = compose_hydra(["hydra/launcher=slurm"]).hydra.launcher
    assert "submitit" in slurm._target_ and slurm.max_num_timeout >= 1
    assert "submitit" in compose_hydra(["hydra/launcher=submitit_slurm"]).hydra.launcher._target_


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is None, reason="needs .[ray]")
def test_ray_launcher_composes():
    assert "RayLauncher" in compose_hydra(["hydra/launcher=ray_cluster"]).hydra.launcher._target_


def sweep(tmp_path: Path, overrides: list[str], timeout: float = 400):
    sweep_dir = tmp_path / "sweep"
    proc = run_module(
        "sacpipe.main", ["--multirun", *SWEEP_TINY, *overrides, f"hydra.sweep.dir={sweep_dir}"], timeout=timeout
    )
    return proc, sweep_dir


def test_joblib_sweep_runs_every_job_in_its_folder_and_the_report_aggregates_it(tmp_path: Path):
    proc, sweep_dir = sweep(
        tmp_path, ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "alpha=fixed,auto", "seed=0,1"]
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summaries = sorted(sweep_dir.glob("*/seed*/summary.json"))
    # SWEEP/<setting: its overrides without the seed (Hydra's override_dirname)>/seed<N>
    excluded = OmegaConf.load(CONF_DIR / "config.yaml").hydra.job.config.override_dirname.exclude_keys
    kept = [o for o in SWEEP_TINY if o.split("=")[0] not in excluded]
    settings = [setting_name(",".join(sorted([f"alpha={a}", *kept]))) for a in ("auto", "fixed")]
    assert [p.relative_to(sweep_dir).parent.as_posix() for p in summaries] == [
        f"{s}/seed{n}" for s in settings for n in (0, 1)
    ]
    for path in summaries:
        assert json.loads(path.read_text())["status"] == "completed"
        assert "threads: 1" in (path.parent / "config.yaml").read_text()  # 2 cores / 2 parallel jobs

    proc = run_module("sacpipe.report", [str(sweep_dir), "--at", "80,160"])
    assert proc.returncode == 0, proc.stderr
    text = (sweep_dir / "report.md").read_text()
    table, seeds = text.split("## Each seed")
    rows = [line for line in table.splitlines() if line.startswith("| alpha=")]
    assert len(rows) == 2 and all("| 2/2 |" in row and "2 completed" in row for row in rows)
    assert len([line for line in seeds.splitlines() if line.startswith("| alpha=")]) == 4  # a row per job
    assert "eval @ 80" in text and "[95% CI]" in text
    assert "| alpha=auto |" in proc.stdout  # the table is printed too
    for png in ("eval_return.png", "reward_per_step.png"):
        assert (sweep_dir / png).stat().st_size > 10_000


def test_the_same_sweep_with_a_larger_total_steps_trains_its_runs_further_in_place(tmp_path: Path):
    proc, sweep_dir = sweep(tmp_path, ["seed=0"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    (first,) = sweep_dir.glob("*/seed0/summary.json")
    assert json.loads(first.read_text())["env_steps"] == 160
    proc, _ = sweep(tmp_path, ["seed=0", "total_steps=240"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    (again,) = sweep_dir.glob("*/seed*/summary.json")  # no new setting folder beside the run
    summary = json.loads(again.read_text())
    assert again == first and summary["env_steps"] == 240 and summary["resumes"] == 1


def test_a_sweep_into_a_live_run_is_refused_and_changes_nothing_there(tmp_path: Path):
    from ..adversarial.test_checkpoint_attacks import tree

    proc, sweep_dir = sweep(tmp_path, ["seed=0"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    (run_dir,) = (p.parent for p in sweep_dir.glob("*/seed0/summary.json"))
    shutil.rmtree(run_dir / ".hydra")  # as a run still in its first moments would be
    before = tree(run_dir)
    with RunLock(run_dir):  # another sweep's job is training there
        proc, _ = sweep(tmp_path, ["seed=0", "total_steps=240"])
    assert proc.returncode == 1, proc.stderr[-3000:]  # the sweep says that a job was refused
    assert "Traceback" not in proc.stderr
    assert f"job in {run_dir} refused, nothing there changed" in proc.stderr and "in use by another" in proc.stderr
    assert "1 refused" in proc.stderr
    assert tree(run_dir) == before  # no .hydra record, no summary.json "failed"
    assert not list(sweep_dir.glob(".sacpipe-jobs-*"))


def test_a_sweep_rerun_with_another_config_refuses_and_rewrites_nothing(tmp_path: Path):
    from ..adversarial.test_checkpoint_attacks import tree

    extra = tmp_path / "extra" / "schedule"
    extra.mkdir(parents=True)
    schedule = extra / "edited.yaml"
    text = "defaults:\n  - /schema_schedule@_here_\n  - _self_\nname: edited\nsessions:\n  - {episodes: %s}\n"
    schedule.write_text(text % "null")
    overrides = ["seed=0,1", "schedule=edited", f"hydra.searchpath=[file://{tmp_path / 'extra'}]"]
    proc, sweep_dir = sweep(tmp_path, overrides)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (setting,) = (p for p in sweep_dir.iterdir() if p.is_dir())
    before = tree(setting)
    schedule.write_text(text % "3")  # the schedule file edited, the command the same
    proc, _ = sweep(tmp_path, overrides)
    assert proc.returncode == 1 and "2 refused" in proc.stderr, proc.stderr[-3000:]
    assert proc.stderr.count("started with another config") == 2 and "Traceback" not in proc.stderr
    assert tree(setting) == before  # .hydra/config.yaml of each finished run as it trained


def test_a_job_whose_run_left_no_checkpoint_starts_again_its_files_set_aside(tmp_path: Path):
    """A job killed before its first checkpoint (kill -9, a node lost, a preemption while it was
    set up) leaves files no resume can continue: the sweep's command run again (or a requeued job)
    starts the job again, those files set aside, not mixed with the new run's, and the report reads
    the new run only. Refused instead: a folder whose stopped run has another config (another
    sweep's; its config.yaml cut short, the job's Hydra record says it), or says no config at all,
    and a completed run whose checkpoints are gone."""
    from ..adversarial.test_checkpoint_attacks import tree

    overrides = ["seed=0", "logger.backends=[csv,tensorboard]"]
    proc, sweep_dir = sweep(tmp_path, overrides)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (run_dir,) = (p.parent for p in sweep_dir.glob("*/seed0/summary.json"))
    shutil.rmtree(run_dir / "checkpoints")  # a completed run whose checkpoints were removed
    before = tree(run_dir)
    proc, _ = sweep(tmp_path, overrides)
    assert proc.returncode == 1 and "whose checkpoints are gone" in proc.stderr, proc.stderr[-3000:]
    assert tree(run_dir) == before
    (run_dir / "summary.json").unlink()  # as a kill -9 before the first checkpoint leaves it
    hydra_config = (run_dir / ".hydra" / "config.yaml").read_text()
    (run_dir / "config.yaml").write_text("env: {")  # cut short: the job's Hydra record is read
    (run_dir / ".hydra" / "config.yaml").write_text(hydra_config.replace("batch_size: 16", "batch_size: 8"))
    before = tree(run_dir)
    proc, _ = sweep(tmp_path, overrides)
    assert proc.returncode == 1 and "started with another config: buffer.batch_size" in proc.stderr, proc.stderr[-3000:]
    assert tree(run_dir) == before
    (run_dir / ".hydra" / "config.yaml").write_text("[")  # neither says the run's config
    proc, _ = sweep(tmp_path, overrides)
    assert proc.returncode == 1 and "neither config.yaml nor .hydra/config.yaml" in proc.stderr, proc.stderr[-3000:]
    (run_dir / ".hydra" / "config.yaml").write_text(hydra_config)
    proc, _ = sweep(tmp_path, overrides)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "held a run that left no checkpoint, so nothing to resume: the job starts again" in proc.stderr
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "completed"
    (aside,) = (run_dir / "set-aside").iterdir()
    assert sorted(p.name for p in aside.iterdir()) == [".hydra", "config.yaml", "metrics", "run.json", "tensorboard"]
    assert (aside / "config.yaml").read_text() == "env: {"  # the stopped run's files, as they were
    assert len(list((run_dir / "tensorboard").rglob("events.*"))) == 1  # the new run's only
    assert [run.path for run in find_runs(sweep_dir)] == [run_dir]


def test_a_sweep_over_sessions_given_inline_continues_its_runs(tmp_path: Path):
    """Sessions given on the command line are saved under a name made of them; the job's composed
    config keeps its option's name: a label, not a setting, so the sweep's command run again with a
    larger budget continues the run instead of refusing it as another config's."""
    overrides = ["seed=0", "schedule.sessions=[{episodes:2,max_episode_steps:30},{episodes:null}]"]
    proc, sweep_dir = sweep(tmp_path, overrides)
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc, _ = sweep(tmp_path, [*overrides, "total_steps=240"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    (summary,) = sweep_dir.glob("*/seed0/summary.json")
    assert json.loads(summary.read_text())["env_steps"] == 240
    assert "name: custom 2 x 30, rest x env" in (summary.parent / "config.yaml").read_text()  # as it was saved


def test_a_failing_job_does_not_stop_the_sweep_and_is_reported(tmp_path: Path):
    # A model file that does not exist passes the sweep's check (env kwargs go to the env as they
    # are) and fails its job as the env is made; the other setting runs.
    proc, sweep_dir = sweep(tmp_path, ["+env.kwargs.xml_file=missing.xml,inverted_pendulum.xml", "seed=0"])
    assert proc.returncode == 1 and "sweep done, 1 failed" in proc.stderr, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    (bad_dir,) = sweep_dir.glob("*xml_file=missing.xml*/seed0")
    (good_dir,) = sweep_dir.glob("*xml_file=inverted_pendulum.xml*/seed0")
    bad = json.loads((bad_dir / "summary.json").read_text())
    good = json.loads((good_dir / "summary.json").read_text())
    assert bad["status"] == "failed" and "xml_file='missing.xml'" in bad["error"]
    assert good["status"] == "completed" and good["env_steps"] == 160
    path = report(sweep_dir)
    text = path.read_text()
    assert "1 failed" in text and "## Failed jobs" in text and "cannot be made" in text


def test_report_on_an_unfinished_sweep_and_on_one_run(tmp_path: Path, tiny_run: Path):
    running = tmp_path / "sweep" / "alpha=auto" / "seed0" / ".hydra"
    running.mkdir(parents=True)  # a job that has started and not finished
    runs = find_runs(tmp_path / "sweep")
    assert [(r.setting, r.status) for r in runs] == [("alpha=auto", "running")]
    text = report(tmp_path / "sweep").read_text()
    assert "| 0/1 |" in text and "| 1 running |" in text

    single = report(tiny_run, out=tmp_path / "single")
    assert "| 1/1 |" in single.read_text()


def test_report_tells_running_runs_by_their_lock(tmp_path: Path, tiny_run: Path):
    resumed = tmp_path / "sweep" / "alpha=auto" / "seed0"
    shutil.copytree(tiny_run, resumed)
    summary = json.loads((resumed / "summary.json").read_text())
    (resumed / "summary.json").write_text(json.dumps({**summary, "status": "interrupted"}))
    (resumed / "resumes" / "2026-12-13_23-00-00" / ".hydra").mkdir(parents=True)  # a resume's record, not a run
    killed = tmp_path / "sweep" / "alpha=auto" / "seed1"
    (killed / ".hydra").mkdir(parents=True)
    (killed / ".lock").write_text("12345")  # trained, killed before any summary
    with RunLock(resumed):  # a resume of it is training now
        assert [r.status for r in find_runs(tmp_path / "sweep")] == ["running", "stopped"]
        with pytest.raises(RunDirError, match="in use by another sacpipe process"):
            RunLock(resumed).__enter__()
    assert [r.status for r in find_runs(tmp_path / "sweep")] == ["interrupted", "stopped"]
    text = report(tmp_path / "sweep", [100]).read_text()
    assert "1 interrupted, 1 stopped" in text and "eval @ 100: IQM [95% CI]" in text


def test_report_refuses_bad_paths(tmp_path: Path):
    with pytest.raises(NoRunsError):
        find_runs(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(NoRunsError):
        find_runs(tmp_path / "empty")
    proc = run_module("sacpipe.report", [str(tmp_path / "missing")])
    assert proc.returncode == 2 and "not a directory" in proc.stderr


def test_wandb_sweep_groups_runs_by_setting_offline(tmp_path: Path):
    proc, sweep_dir = sweep(tmp_path, ["logger=wandb", "seed=0,1"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    (setting,) = [p for p in sweep_dir.iterdir() if p.is_dir() and not p.name.startswith(".")]
    for seed in (0, 1):
        (data,) = (setting / f"seed{seed}" / "wandb").glob("offline-run-*/run-*.wandb")
        (run,) = [r.run for r in wandb_records(data) if r.WhichOneof("record_type") == "run"]
        assert run.run_group == f"{sweep_dir.name}/{setting.name}"  # group = the setting
        assert f"seed{seed}" in run.display_name
        assert any("episode/return" in row for row in wandb_history(data))
        summary = {
            i.key: json.loads(i.value_json)
            for r in wandb_records(data)
            if r.HasField("summary")
            for i in r.summary.update
        }
        assert summary["summary/status"] == "completed" and summary["summary/seed"] == seed


def test_optuna_search_maximises_the_final_eval_return_main_returns(tmp_path: Path):
    from omegaconf import OmegaConf

    out = tmp_path / "optuna"
    proc = run_module(
        "sacpipe.main",
        [
            "hparams_search=halfcheetah_optuna",
            *(o for o in SWEEP_TINY if not o.startswith("buffer.batch_size")),  # searched here
            "hydra.sweeper.n_trials=2",
            f"hydra.sweep.dir={out}",
        ],
        timeout=400,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    finals = [json.loads((out / f"trial{i}" / "summary.json").read_text())["final_eval_return"] for i in (0, 1)]
    results = OmegaConf.load(out / "optimization_results.yaml")
    assert results.best_value == max(finals)
    assert set(results.best_params) == {
        "optim.actor_lr",
        "optim.critic_lr",
        "buffer.batch_size",
        "loss.tau",
        "alpha.target_entropy",
    }


def test_setting_folder_names_stay_short_and_distinct():
    from sacpipe.schemas import setting_name

    long_a, long_b = ",".join(f"k{i}=1" for i in range(60)), ",".join(f"k{i}=2" for i in range(60))
    assert len(setting_name(long_a)) <= 150 and setting_name(long_a) != setting_name(long_b)
    assert setting_name("") == "default" and setting_name("alpha=auto") == "alpha=auto"


def test_report_orders_settings_by_number():
    from sacpipe.report_notes import natural_key

    names = ["steps=1000", "steps=30", "steps=500", "steps=100"]
    assert sorted(names, key=natural_key) == ["steps=30", "steps=100", "steps=500", "steps=1000"]


@pytest.mark.parametrize("swept", ["logger=csv,none", "total_steps=300,400", "progress=true,false"])
def test_a_sweep_whose_jobs_would_share_one_folder_is_refused_before_anything(swept: str, tmp_path: Path):
    sweep = tmp_path / "sweep"
    proc = run_module("sacpipe.main", ["--multirun", swept, "env=inverted_pendulum", f"hydra.sweep.dir={sweep}"])
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [
        f"sacpipe: {swept}: a sweep over {swept.partition('=')[0]} gives its jobs one folder (it is no part of a "
        "job's folder name): run one sweep per value, each with its own hydra.sweep.dir"
    ]
    assert not sweep.exists()
