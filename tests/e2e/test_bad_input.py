"""A wrong value fails before any env is built: exit 2, one clear line (what Hydra refuses while
composing the config too)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sacpipe.config import ConfigError
from sacpipe.validation import validate

from ..conftest import ROOT, compose_config, run_module

# Refused by Hydra while composing (unknown group option, wrong type): through the CLI.
HYDRA_CASES = {
    "env=nope": ("env=nope is not an option of env", "halfcheetah"),
    "loss=nope": ("loss", "twin_q"),
    "total_steps=abc": ("total_steps=abc", "could not be converted to Integer"),
    "seed=abc": ("seed=abc", "could not be converted to Integer"),
    "total_step=600": ("total_step", "did you mean total_steps?"),  # without +: Hydra's "Could not override"
    "total_steps=[": ("no viable alternative", "override syntax"),
    "env.kwargs.forward_reward_weight=2": ("env.kwargs takes new keys with +", "+env.kwargs.forward_reward_weight=2"),
    "--episodes=3": ("unknown option --episodes=3", "key=value settings"),
}
# Refused by sacpipe.config.validate: in-process (the same function the CLI calls), plus one
# through the CLI for the exit status and the one-line message.
VALUE_CASES = {
    "total_steps=-1": ("total_steps", "integer >= 1"),
    "alpha=fixed alpha.value=-0.5": ("alpha.value", "> 0"),
    "prefill.episodes=3 prefill.steps=0": ("prefill.steps", ">= 1"),
    "buffer.size=100 buffer.batch_size=256": ("buffer.batch_size", "at most buffer.size"),
    "device=cuda": ("device", "no CUDA GPU"),
    "env=gym": ("env.id", "required"),
    "env=gym env.id=NoSuchEnv-v0": ("env.id", "registered"),
    "network.activation=sigmoid": ("network.activation", "relu"),
    "schedule.sessions=[{episodes:null},{episodes:3}]": ("schedule.sessions[0].episodes", "only the last"),
    "schedule.sessions=[{episodes:0}]": ("schedule.sessions[0].episodes", ">= 1"),
    "eval.target_return=inf": ("eval.target_return", "finite"),
    "eval.max_episode_steps=0": ("eval.max_episode_steps", "an integer >= 1"),
    "cudagraphs=true device=cpu": ("cudagraphs", "need a CUDA device"),
    "compile_mode=default": ("compile_mode", "unless compile=true"),
    "compile=true compile_mode=fast": ("compile_mode", "reduce-overhead"),
}
ONE_VALUE_CASE = "buffer.size=100 buffer.batch_size=256"
CLI_CASES = {**HYDRA_CASES, ONE_VALUE_CASE: VALUE_CASES[ONE_VALUE_CASE]}


@pytest.mark.parametrize("overrides", list(CLI_CASES))
def test_bad_value_is_refused_clearly(overrides, tmp_path: Path):
    key, hint = CLI_CASES[overrides]
    run_dir = tmp_path / "run"
    proc = run_module("sacpipe.main", [*overrides.split(), f"hydra.run.dir={run_dir}"], timeout=120)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("sacpipe: ") and key in line and hint in line, proc.stderr
    assert not (run_dir / "summary.json").exists()  # nothing was trained
    assert not (run_dir / "checkpoints").exists()


@pytest.mark.parametrize("overrides", list(VALUE_CASES))
def test_validation_names_the_key_and_what_is_allowed(overrides):
    key, hint = VALUE_CASES[overrides]
    with pytest.raises(ConfigError) as err:
        validate(compose_config(overrides.split()))
    assert err.value.key == key and hint in str(err.value), str(err.value)


def test_discrete_env_is_refused(tmp_path: Path):
    proc = run_module("sacpipe.main", ["env=gym", "env.id=CartPole-v1", f"hydra.run.dir={tmp_path}"], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "CartPole-v1" in proc.stderr and "Box" in proc.stderr


def test_evaluate_bad_checkpoint_path(tmp_path: Path):
    proc = run_module("sacpipe.evaluate", [f"checkpoint={tmp_path / 'missing'}"], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "no checkpoint" in proc.stderr


def test_run_dir_holding_a_run_is_refused(tiny_run: Path):
    before = (tiny_run / "summary.json").read_text()
    proc = run_module("sacpipe.main", ["env=inverted_pendulum", f"hydra.run.dir={tiny_run}"], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "already holds a run" in proc.stderr
    assert (tiny_run / "summary.json").read_text() == before


@pytest.mark.parametrize("where", ["hydra.run.dir", "hydra.sweep.dir"])
def test_an_output_folder_that_cannot_be_made_is_one_line(where, tmp_path: Path):
    too_long = tmp_path / ("x" * 300)  # longer than a file name may be
    mode = ["--multirun", "seed=0"] if where == "hydra.sweep.dir" else []
    proc = run_module("sacpipe.main", [*mode, "env=inverted_pendulum", f"{where}={too_long}"], timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    (line,) = proc.stderr.strip().splitlines()
    assert "File name too long" in line and line.startswith("sacpipe: ")


@pytest.mark.parametrize(
    ("content", "said"),
    [
        (b"total_steps: [1, 2\n", "line 3: not valid YAML: while parsing a flow sequence"),
        (b"total_steps: 5\xff\xfe\n", "not UTF-8 text (invalid start byte"),
        (b'total_steps: !!python/object/apply:os.system ["touch PWNED"]\n', "a tag that would run Python is refused"),
    ],
    ids=["syntax", "not-utf8", "python-tag"],
)
def test_a_config_file_that_is_not_plain_yaml_is_one_line_naming_it(content, said, tmp_path: Path):
    conf = tmp_path / "conf" / "experiment"
    conf.mkdir(parents=True)
    (conf / "mine.yaml").write_bytes(b"# @package _global_\n" + content)
    run_dir = tmp_path / "run"
    args = ["--config-dir", str(tmp_path / "conf"), "experiment=mine", f"hydra.run.dir={run_dir}"]
    proc = run_module("sacpipe.main", args, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(conf / "mine.yaml") in lines[0] and said in lines[0], lines
    assert not run_dir.exists() and not (ROOT / "PWNED").exists()


@pytest.mark.parametrize(
    "command",
    [
        ["sacpipe.main", "env=inverted_pendulum", "total_steps=300", "eval.video=true", "hydra.run.dir={run}"],
        ["sacpipe.checkpoint", "trust", "{run}"],
    ],
    ids=["main", "checkpoint"],
)
def test_a_mujoco_gl_that_mujoco_refuses_is_one_line_in_every_entry_point(command, tmp_path: Path, monkeypatch):
    run_dir = tmp_path / "run"
    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    import os
    import subprocess
    import sys

    args = [a.format(run=run_dir) for a in command]
    env = dict(os.environ, MUJOCO_GL="nonsense")
    proc = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [
        "sacpipe: invalid value for environment variable MUJOCO_GL: nonsense: unset it (sacpipe then uses egl), "
        "or set egl, osmesa or glfw"
    ]
    assert not run_dir.exists()  # no empty run folder left


@pytest.mark.parametrize(("level", "said"), [("info", False), ("nonsense", True)])
def test_rl_logging_level_in_any_case_or_unknown_does_not_stop_a_command(level, said):
    import os
    import subprocess
    import sys

    env = dict(os.environ, RL_LOGGING_LEVEL=level)
    proc = subprocess.run(
        [sys.executable, "-m", "sacpipe.main", "--help"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert ("RL_LOGGING_LEVEL=nonsense is not a logging level" in proc.stderr) is said
