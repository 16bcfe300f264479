"""What the libraries underneath print: only what a user can act on.

Each test runs a fresh interpreter, since both handlers are process-wide and set once.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest


def python(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "RL_LOGGING_LEVEL"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_a_halfcheetah_run_prints_no_settotalmass_warning_and_writes_no_mujoco_log(tmp_path: Path):
    tiny = ["total_steps=120", "prefill.episodes=1", "prefill.steps=50", "buffer.batch_size=16"]
    tiny += ["network.hidden_sizes=[16]", "eval.every=120", "eval.episodes=1", "env.max_episode_steps=60"]
    args = ["-m", "sacpipe.main", "env=halfcheetah", *tiny, "threads=1", "progress=false", "logger=none"]
    proc = python([*args, f"hydra.run.dir={tmp_path / 'run'}"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "settotalmass" not in proc.stdout + proc.stderr
    assert "Initialized LazyTensorStorage" not in proc.stdout + proc.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_other_mujoco_warnings_still_reach_stderr(tmp_path: Path):
    code = """
import mujoco, numpy as np
from sacpipe.config import EnvConfig
from sacpipe.envs import make_env

make_env(EnvConfig(name="hc", id="HalfCheetah-v5"))
xml = '<mujoco><worldbody><body><freejoint/><geom size="1"/></body></worldbody></mujoco>'
model = mujoco.MjModel.from_xml_string(xml)
data = mujoco.MjData(model)
data.qvel[:] = np.nan
mujoco.mj_step(model, data)
"""
    proc = python(["-c", code], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "settotalmass" not in proc.stdout + proc.stderr
    assert "Nan, Inf or huge value in QVEL" in proc.stderr


@pytest.mark.parametrize("first", ["sacpipe", "torchrl"])
def test_no_torchrl_info_line_whichever_is_imported_first(tmp_path: Path, first: str):
    code = f"""
import {first}
import sacpipe, torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

ReplayBuffer(storage=LazyTensorStorage(10)).extend(TensorDict(x=torch.zeros(2, 3), batch_size=[2]))
"""
    proc = python(["-c", code], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Initialized LazyTensorStorage" not in proc.stdout + proc.stderr
