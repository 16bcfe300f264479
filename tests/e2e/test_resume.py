"""Never lose a run: exact resume, signals, kill -9 mid-write, divergence, safe and checked loading.

Most tests drive the trainer in-process (a tiny run takes a few seconds); the ones about
processes (signals, kill -9, a full disk, the CLI's messages) run the CLI in a subprocess.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tensordict
import torch
from tensordict import NonTensorData, TensorDict

from sacpipe.checkpoint import (
    CheckpointMismatchError,
    UnsafeCheckpointError,
    checkpoints_in,
    load_components,
    read_tensors,
)
from sacpipe.envs import make_env
from sacpipe.loggers import csv_texts
from sacpipe.networks import make_actor
from sacpipe.resume import ResumeError, dropped_record, resumed_config
from sacpipe.trainer import DivergenceError, train
from sacpipe.validation import validate

from ..conftest import ROOT, SHORT_EPISODES, TINY, compose_config, read_scalar, reseal, run_module, train_inprocess

GROUPS = {"env", "alpha", "loss", "logger", "schedule"}
CROSSQ = ["loss=crossq", "loss.critic_hidden_sizes=[32,32]", "loss.renorm.warmup_steps=200"]


def resume_here(run_dir: Path, overrides: list[str], checkpoint: Path | None = None) -> dict:
    """What ``python -m sacpipe.main resume=RUN_DIR OVERRIDES`` does, in-process."""
    checkpoint = checkpoint or checkpoints_in(run_dir / "checkpoints")[-1]
    cfg = resumed_config(checkpoint, compose_config(overrides), overrides, GROUPS)
    validate(cfg)
    return train(cfg, run_dir, resume_from=checkpoint)


def saved_tensors(run_dir: Path) -> dict[str, TensorDict]:
    """Every tensor of the newest checkpoint, by component."""
    return read_tensors(checkpoints_in(run_dir / "checkpoints")[-1])


@pytest.mark.parametrize(
    "overrides",
    [
        ["env=inverted_pendulum"],
        ["env=halfcheetah", *SHORT_EPISODES, "loss=value_sac", "env.max_episode_steps=70"],
        ["env=inverted_pendulum_bullet", "alpha=fixed"],
        ["env=inverted_pendulum", "compile=true"],
        # the renorm's warmup (200 train-mode passes) ends after the resume, the policy delay spans it
        ["env=halfcheetah", *SHORT_EPISODES, "env.max_episode_steps=70", *CROSSQ],
    ],
    ids=[
        "twin_q-pendulum",
        "value_sac-halfcheetah",
        "bullet-fixed_alpha",
        "twin_q-pendulum-compiled",
        "crossq-halfcheetah",
    ],
)
def test_resumed_run_is_identical_to_an_uninterrupted_one(overrides, tmp_path: Path):
    # Stopped at 240 (mid-episode: 70-step episodes, checkpoints every 120) and resumed to 480, a
    # run must end with the same parameters, optimizer, buffer, RNGs and metrics as one that ran
    # 480 steps at once.
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train_inprocess(straight, [*overrides, *TINY, "total_steps=480"])
    first = train_inprocess(resumed, [*overrides, *TINY, "total_steps=240"])
    assert first["status"] == "completed" and first["env_steps"] == 240
    summary = resume_here(resumed, ["total_steps=480"])
    assert summary["status"] == "completed" and summary["env_steps"] == 480 and summary["resumes"] == 1

    a, b = saved_tensors(straight), saved_tensors(resumed)
    assert set(a) == set(b) >= {"loss", "optimizer", "replay_buffer", "rng", "collector", "loss_window"}
    for name in a:
        assert (a[name] == b[name]).all(), f"{name} differs after the resume"
    assert csv_texts(straight) == csv_texts(resumed)
    evals = read_scalar(resumed, "eval/return_mean")
    assert [s for s, _ in evals] == [120, 240, 360, 480]  # no row lost or repeated at the seam


def test_resume_drops_rows_logged_after_the_checkpoint(tmp_path: Path):
    # kill -9 after the checkpoint at 120 but after rows up to 240 were logged: the resume
    # rewrites 121..240 once, not twice.
    run_dir = tmp_path / "run"
    train_inprocess(run_dir, ["env=inverted_pendulum", *TINY])
    ckpt_120 = checkpoints_in(run_dir / "checkpoints")[0]
    rows_before = read_scalar(run_dir, "episode/return")
    resume_here(run_dir, [], checkpoint=ckpt_120)
    rows_after = read_scalar(run_dir, "episode/return")
    assert rows_after == rows_before  # same seed, same steps: the same rows, none doubled
    assert [p.name for p in checkpoints_in(run_dir / "checkpoints")] == [
        "checkpoint-000000000120",
        "checkpoint-000000000240",
    ]
    assert (run_dir / "checkpoints" / "checkpoint-000000000240.abandoned").is_dir()  # the old future, set aside


def test_refused_and_allowed_overrides(tiny_run: Path):
    checkpoint = checkpoints_in(tiny_run / "checkpoints")[-1]
    with pytest.raises(ResumeError, match=r"optim.actor_lr=0.1.*would change the experiment"):
        resumed_config(checkpoint, compose_config(["optim.actor_lr=0.1"]), ["optim.actor_lr=0.1"], GROUPS)
    with pytest.raises(ResumeError, match="env=halfcheetah"):
        resumed_config(checkpoint, compose_config(["env=halfcheetah"]), ["env=halfcheetah"], GROUPS)
    longer = ["eval.max_episode_steps=2000"]  # in a resumable node, but it changes what an eval return sums
    with pytest.raises(ResumeError, match=r"eval.max_episode_steps=2000 would change the experiment"):
        resumed_config(checkpoint, compose_config(longer), longer, GROUPS)
    for dropping in (["logger=none"], ["logger.backends=[wandb]"]):  # the report would end where it resumed
        cfg = resumed_config(checkpoint, compose_config(dropping), dropping, GROUPS)
        assert "cannot go on with logger.backends=" in str(dropped_record(checkpoint, cfg))
    allowed = ["total_steps=999", "eval.every=60", "logger=wandb", "progress=true", "compile=true"]
    cfg = resumed_config(checkpoint, compose_config(allowed), allowed, GROUPS)
    assert cfg.total_steps == 999 and cfg.eval.every == 60 and "wandb" in cfg.logger.backends and cfg.compile
    assert cfg.eval.episodes == 1  # untouched keys keep the run's own values (TINY), not the defaults
    assert cfg.env.id == "InvertedPendulum-v5" and cfg.network.hidden_sizes == [32, 32]


def test_going_on_without_the_csv_record_is_refused_unless_nothing_is_left_to_train(tiny_run: Path, tmp_path: Path):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)  # completed at 240 env steps
    done = run_module("sacpipe.main", [f"resume={run}", "logger=none"], timeout=120)
    assert done.returncode == 0 and "already completed 240 env steps" in done.stderr, done.stderr[-2000:]
    further = run_module("sacpipe.main", [f"resume={run}", "logger=none", "total_steps=480"], timeout=120)
    assert further.returncode == 2 and "Traceback" not in further.stderr, further.stderr[-2000:]
    assert f"{run} cannot go on with logger.backends=[]: that stops its csv record" in further.stderr
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    assert dropped_record(checkpoint, compose_config(["env=inverted_pendulum", *TINY, "logger=tensorboard"])) is None


def test_cli_refuses_an_override_that_changes_the_experiment(tiny_run: Path):
    proc = run_module("sacpipe.main", [f"resume={tiny_run}", "network.hidden_sizes=[64,64]"], timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "network.hidden_sizes=[64,64] would change the experiment" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_forced_nan_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path: Path, monkeypatch):
    from sacpipe.losses.twin_q import TwinQSACLoss

    forward = TwinQSACLoss.forward
    calls = {"n": 0}

    def poisoned(self, batch):
        out = forward(self, batch)
        calls["n"] += 1
        if calls["n"] == 150:  # update 150 falls between the checkpoints at 120 and 240 env steps
            out["loss_qvalue"] = out["loss_qvalue"] * float("nan")
        return out

    monkeypatch.setattr(TwinQSACLoss, "forward", poisoned)
    run_dir = tmp_path / "run"
    with pytest.raises(DivergenceError, match=r"loss_qvalue = nan at env step \d+ \(update 150\)"):
        train_inprocess(run_dir, ["env=inverted_pendulum", *TINY])
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "failed" and "loss_qvalue = nan" in summary["error"]
    kept = checkpoints_in(run_dir / "checkpoints")
    assert [p.name for p in kept] == ["checkpoint-000000000120"]
    loss_state = saved_tensors(run_dir)["loss"]
    assert all(torch.isfinite(t).all() for t in loss_state.values(True, True) if t.is_floating_point())


def test_nan_parameter_is_caught_before_it_is_saved(tmp_path: Path, monkeypatch):
    from sacpipe.trainer import Trainer

    step = Trainer.update

    def corrupting(self, batch):
        out = step(self, batch)
        if self.state["env_steps"] == 200:
            with torch.no_grad():
                self.loss.log_alpha.fill_(float("inf"))
        return out

    monkeypatch.setattr(Trainer, "update", corrupting)
    run_dir = tmp_path / "run"
    with pytest.raises(DivergenceError, match=r"at env step 20\d"):
        train_inprocess(run_dir, ["env=inverted_pendulum", *TINY])
    assert [p.name for p in checkpoints_in(run_dir / "checkpoints")] == ["checkpoint-000000000120"]
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "failed"


class _Exploit:
    """Unpickling this would create a marker file: the stand-in for code run from a checkpoint."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def _copy_run(run_dir: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns(".lock"))
    return copy


def _component(run_dir: Path, name: str) -> Path:
    newest = checkpoints_in(run_dir / "checkpoints")[-1]
    return next((newest / "components").glob(f"*-{name}"))


def test_pickle_in_a_checkpoint_is_refused_and_never_run(tiny_run: Path, tmp_path: Path):
    run_dir = _copy_run(tiny_run, tmp_path)
    marker = tmp_path / "pwned"
    actor = _component(run_dir, "actor")
    shutil.rmtree(actor / "state")
    with (actor / "state.pt").open("wb") as file:
        pickle.dump({"module.0.weight": _Exploit(str(marker))}, file)
    reseal(actor)  # a crafted checkpoint carries matching integrity records
    proc = run_module("sacpipe.evaluate", [f"checkpoint={run_dir}", "episodes=1"], timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "pickled objects" in proc.stderr and "Traceback" not in proc.stderr
    assert not marker.exists()


def test_pickled_tensordict_field_is_refused(tiny_run: Path, tmp_path: Path):
    # TensorDict's directory format pickles non-tensor values it cannot write as JSON; a crafted
    # checkpoint could hide code there. Loading passes allow_pickle=False.
    run_dir = _copy_run(tiny_run, tmp_path)
    marker = tmp_path / "pwned"
    actor = _component(run_dir, "actor")
    state = tensordict.load(actor / "state", allow_pickle=False).to_dict()
    state["evil"] = NonTensorData(_Exploit(str(marker)))
    shutil.rmtree(actor / "state")
    TensorDict(state, batch_size=[]).memmap(actor / "state")
    reseal(actor)
    env = make_env(compose_config(["env=inverted_pendulum"]).env)
    net = compose_config(["env=inverted_pendulum", "network.hidden_sizes=[32,32]"]).network
    actor_module = make_actor(net, env.observation_spec, env.action_spec)
    with pytest.raises(UnsafeCheckpointError, match="pickled"):
        load_components(checkpoints_in(run_dir / "checkpoints")[-1], {"actor": actor_module})
    assert not marker.exists()


def test_truncated_checkpoint_gives_a_clear_error(tiny_run: Path, tmp_path: Path):
    run_dir = _copy_run(tiny_run, tmp_path)
    weights = max((_component(run_dir, "loss") / "state").rglob("*.memmap"), key=lambda p: p.stat().st_size)
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 3])
    newest = checkpoints_in(run_dir / "checkpoints")[-1]
    proc = run_module("sacpipe.main", [f"resume={newest}", "total_steps=480"], timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "damaged or incomplete" in proc.stderr and "(truncated or grown)" in proc.stderr
    assert "checkpoint-000000000120" in proc.stderr  # the other one, to fall back on
    assert "Traceback" not in proc.stderr
    # Resuming the run (not that checkpoint) falls back to the older one and says why.
    proc = run_module("sacpipe.main", [f"resume={run_dir}", "total_steps=480", "threads=1"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"{newest.name} is damaged" in proc.stderr and weights.name in proc.stderr
    assert "using the older checkpoint-000000000120" in proc.stderr


def test_shape_mismatch_is_named(tiny_run: Path, tmp_path: Path):
    env = make_env(compose_config(["env=inverted_pendulum"]).env)
    net = compose_config(["network.hidden_sizes=[64,64]"]).network
    actor = make_actor(net, env.observation_spec, env.action_spec)
    with pytest.raises(CheckpointMismatchError, match=r"actor.*\[32, 4\] in the checkpoint, \[64, 4\] here"):
        load_components(checkpoints_in(tiny_run / "checkpoints")[-1], {"actor": actor})
    # Through the CLI: a checkpoint whose config no longer matches its weights.
    run_dir = _copy_run(tiny_run, tmp_path)
    value = _component(run_dir, "config") / "value.json"
    config = json.loads(value.read_text())
    config["network"]["hidden_sizes"] = [64, 64]
    value.write_text(json.dumps(config))
    reseal(value.parent)  # past the checksum (as a crafted file would be): the shape check names it
    proc = run_module("sacpipe.evaluate", [f"checkpoint={run_dir}", "episodes=1"], timeout=120)
    assert proc.returncode == 2 and "does not fit the networks" in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def _start(run_dir: Path, overrides: list[str], **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sacpipe.main", *overrides, f"hydra.run.dir='{run_dir}'"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def _wait_for_checkpoint(run_dir: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while not checkpoints_in(run_dir / "checkpoints") and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert checkpoints_in(run_dir / "checkpoints"), "no checkpoint appeared"


def test_sigterm_then_resume(tmp_path: Path):
    # A sweep job's folder: "=" and "," in resume=PATH must reach the resume as a path.
    run_dir = tmp_path / "alpha=auto,schedule=single" / "seed0"
    proc = _start(run_dir, ["env=inverted_pendulum", *TINY, "total_steps=100000"])
    _wait_for_checkpoint(run_dir, proc)
    proc.send_signal(signal.SIGTERM)
    started = time.time()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and time.time() - started < 10, err[-2000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    stopped = summary["env_steps"]
    assert summary["status"] == "interrupted" and checkpoints_in(run_dir / "checkpoints")[-1].name.endswith(
        f"{stopped:012d}"
    )
    resumed = run_module("sacpipe.main", [f"resume={run_dir}", f"total_steps={stopped + 150}"], timeout=120)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"resuming {run_dir} from checkpoint-{stopped:012d}" in resumed.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["env_steps"] == stopped + 150 and summary["resumes"] == 1
    steps = [s for s, _ in read_scalar(run_dir, "episode/index")]
    assert steps == sorted(steps) and [v for _, v in read_scalar(run_dir, "episode/index")] == list(
        range(1, len(steps) + 1)
    )  # every episode counted once across the seam
    assert list((run_dir / "resumes").iterdir())  # the resume's own Hydra record stays inside the run


KILL_DURING_WRITE = """
import os, signal, sys
from sacpipe import checkpoint
save = checkpoint.ReplayBufferAdapter.save
calls = []
def dying_save(self, *args, **kwargs):
    calls.append(1)
    save(self, *args, **kwargs)  # part of the checkpoint is on disk ...
    if len(calls) == 2:
        os.kill(os.getpid(), signal.SIGKILL)  # ... when the process dies
checkpoint.ReplayBufferAdapter.save = dying_save
import runpy
sys.argv = ["sacpipe.main", *sys.argv[1:]]
runpy.run_module("sacpipe.main", run_name="__main__", alter_sys=True)  # python -m sacpipe.main ...
"""


def test_kill9_during_a_checkpoint_write_keeps_the_previous_one(tmp_path: Path):
    run_dir = tmp_path / "run"
    overrides = ["env=inverted_pendulum", *TINY, "total_steps=480", f"hydra.run.dir={run_dir}"]
    proc = subprocess.run(
        [sys.executable, "-c", KILL_DURING_WRITE, *overrides], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    ckpts = run_dir / "checkpoints"
    assert [p.name for p in checkpoints_in(ckpts)] == ["checkpoint-000000000120"]
    assert any(p.name.startswith(".checkpoint-000000000240.stage-") for p in ckpts.iterdir())  # the torn write
    resumed = run_module("sacpipe.main", [f"resume={run_dir}"], timeout=120)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "removed .checkpoint-000000000240.stage-" in resumed.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["env_steps"] == 480
    assert not any(p.name.startswith(".") for p in ckpts.iterdir())


def test_full_disk_is_a_clear_error_and_the_previous_checkpoint_survives(tmp_path: Path):
    # RLIMIT_FSIZE makes any write past 24 KB fail as a full disk would (EFBIG instead of
    # ENOSPC): the buffer's observation file (16 bytes a row) passes it between the checkpoints at 1000 and 2000.
    import resource

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (24_000, 24_000))

    run_dir = tmp_path / "run"
    overrides = ["env=inverted_pendulum", *TINY, "total_steps=2100", "checkpoint.every=1000", "logger.every=500"]
    # (no .pyc writes under the limit: a truncated bytecode cache would break later imports)
    proc = _start(run_dir, overrides, preexec_fn=limit, env=dict(os.environ, PYTHONDONTWRITEBYTECODE="1"))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err[-2000:]
    assert "cannot write a checkpoint" in err and "checkpoint-000000001000 is intact" in err
    assert "Traceback" not in err
    assert [p.name for p in checkpoints_in(run_dir / "checkpoints")] == ["checkpoint-000000001000"]
    assert not any(p.name.startswith(".") for p in (run_dir / "checkpoints").iterdir())  # no torn stage left
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "failed"
    resumed = run_module("sacpipe.main", [f"resume={run_dir}", "total_steps=1100"], timeout=120)
    assert resumed.returncode == 0, resumed.stderr[-2000:]  # the kept checkpoint loads


def test_usr2_checkpoints_then_hands_over_to_submitit(tmp_path: Path, monkeypatch):
    # submitit owns SIGUSR2 (preemption/timeout): the run checkpoints first, then calls its handler.
    from sacpipe.trainer import Trainer

    handed_over = []
    previous = signal.signal(signal.SIGUSR2, lambda signum, frame: handed_over.append(signum))
    step = Trainer.update

    def signalling(self, batch):
        if self.state["env_steps"] == 150:
            os.kill(os.getpid(), signal.SIGUSR2)
        return step(self, batch)

    monkeypatch.setattr(Trainer, "update", signalling)
    try:
        summary = train_inprocess(tmp_path / "run", ["env=inverted_pendulum", *TINY])
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert summary["status"] == "interrupted" and summary["env_steps"] == 150
    assert handed_over == [signal.SIGUSR2]
    assert checkpoints_in(tmp_path / "run" / "checkpoints")[-1].name == "checkpoint-000000000150"


def test_sweep_rerun_continues_its_jobs(tmp_path: Path):
    sweep = tmp_path / "sweep"
    args = ["--multirun", "env=inverted_pendulum", *TINY, "total_steps=1000", "seed=0", f"hydra.sweep.dir={sweep}"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sacpipe.main", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 60
    while not list(sweep.glob("*/seed0")) and time.time() < deadline:
        time.sleep(0.2)
    job = next(sweep.glob("*/seed0"))  # SWEEP/<setting>/seed0
    _wait_for_checkpoint(job, proc)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    stopped = json.loads((job / "summary.json").read_text())["env_steps"]
    assert stopped < 1000
    # The same sweep again (a rerun, or what a requeued SLURM job does): the job continues ...
    again = run_module("sacpipe.main", args, timeout=120)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"resuming {job} from checkpoint-{stopped:012d}" in again.stderr
    summary = json.loads((job / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["env_steps"] == 1000 and summary["resumes"] == 1
    # ... and a finished job is not run again.
    third = run_module("sacpipe.main", args, timeout=120)
    assert third.returncode == 0 and "already completed 1000 env steps" in third.stderr, third.stderr[-3000:]


@pytest.mark.parametrize(
    ("args", "code"),
    [(["seed=5"], 2), ([], 0), (["resume={run}/checkpoints/checkpoint-000000000999"], 2)],
    ids=["refused-override", "already-completed", "missing-checkpoint"],
)
def test_a_refused_or_no_op_resume_leaves_the_lock_as_it_was(args, code, tiny_run: Path, tmp_path: Path):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)  # (copy2: contents and times kept)
    lock = run / ".lock"
    before = (lock.read_bytes(), lock.stat().st_mtime_ns)
    args = [a.format(run=run) for a in args] if any("{run}" in a for a in args) else [f"resume={run}", *args]
    proc = run_module("sacpipe.main", args, timeout=120)
    assert proc.returncode == code, proc.stderr[-2000:]
    assert (lock.read_bytes(), lock.stat().st_mtime_ns) == before


def test_resuming_with_the_overrides_the_run_was_started_with_is_allowed(tiny_run: Path):
    checkpoint = checkpoints_in(tiny_run / "checkpoints")[-1]
    again = ["env=inverted_pendulum", *[o for o in TINY if not o.startswith("total_steps")], "total_steps=480"]
    cfg = resumed_config(checkpoint, compose_config(again), again, GROUPS)  # the same values: nothing changes
    assert cfg.total_steps == 480 and cfg.network.hidden_sizes == [32, 32]
    changed = [*again, "network.hidden_sizes=[64,64]"]
    with pytest.raises(ResumeError, match=r"network.hidden_sizes=\[64,64\] would change the experiment"):
        resumed_config(checkpoint, compose_config(changed), changed, GROUPS)
    with pytest.raises(ResumeError, match="experiment=hopper would change"):  # a preset is never taken as the same
        resumed_config(checkpoint, compose_config(["experiment=hopper"]), ["experiment=hopper"], GROUPS)


def test_a_stopped_run_resumed_to_fewer_steps_than_it_has_is_said_to_be_past_them(tiny_run: Path, tmp_path: Path):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    summary = json.loads((run / "summary.json").read_text())
    (run / "summary.json").write_text(json.dumps({**summary, "status": "interrupted"}))  # stopped at its checkpoint
    before = sorted(p.name for p in run.rglob("*"))
    proc = run_module("sacpipe.main", [f"resume={run}", "total_steps=100"], timeout=120)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert f"{run} is already at env step 240 (its checkpoint), past total_steps=100: nothing to train" in proc.stderr
    assert "continuing" not in proc.stderr and "left" not in proc.stderr
    assert sorted(p.name for p in run.rglob("*")) == before


def test_a_finished_run_whose_checkpoints_were_removed_is_not_called_one_that_never_had_any(tiny_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    shutil.rmtree(run / "checkpoints")
    proc = run_module("sacpipe.main", [f"resume={run}"], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "(completed at env step 240) whose checkpoints are gone" in proc.stderr
    assert "stopped before its first checkpoint" not in proc.stderr and "remove" not in proc.stderr
    assert (run / "summary.json").is_file()
