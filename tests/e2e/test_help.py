"""``--help`` of both CLIs: sacpipe's header, the config groups that are meant as choices, nothing else."""

from __future__ import annotations

from ..conftest import CONF_DIR, ROOT, run_module


def test_train_help_lists_the_groups_and_keys_and_nothing_else():
    proc = run_module("sacpipe.main", ["--help"], timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert out.startswith("sacpipe: Soft Actor-Critic")
    assert "README.md's Configuration" in out and "total_steps" in out
    groups = dict(line.split(": ", 1) for line in out.split("== Config groups")[1].split("==")[1].strip().splitlines())
    meant = {p.name for p in CONF_DIR.iterdir() if p.is_dir() and p.name != "hydra"} | {"sweeps"}
    assert set(groups) == meant  # no conf/..., outputs/..., schema groups
    assert groups["env"].split(", ") == sorted(p.stem for p in (CONF_DIR / "env").glob("*.yaml"))
    assert groups["sweeps"].split(", ") == sorted(p.stem for p in (ROOT / "sweeps").glob("*.yaml"))
    assert "base_" not in out and "schema_" not in out


def test_evaluate_help_is_its_own():
    proc = run_module("sacpipe.evaluate", ["--help"], timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("sacpipe.evaluate:")
    assert "checkpoint: ???" in proc.stdout and "video_format: mp4" in proc.stdout
    assert "env:" not in proc.stdout and "halfcheetah" not in proc.stdout  # no training groups or keys
