"""Shared helpers: composing configs in-process and running the CLIs in a subprocess."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from sacpipe.schemas import register_configs

ROOT = Path(__file__).resolve().parents[1]
CONF_DIR = ROOT / "conf"

# A budget that exercises every part of a run (prefill, updates, episodes ending, evaluation,
# checkpoints, the final eval) in a few seconds.
TINY = [
    "total_steps=240",
    "prefill.episodes=2",
    "prefill.steps=40",
    "buffer.batch_size=32",
    "buffer.size=5000",
    "network.hidden_sizes=[32,32]",
    "eval.every=120",
    "eval.episodes=1",
    "checkpoint.every=120",
    "logger.every=50",
    "progress=false",
    "threads=1",  # the suite runs on two workers, one per core
]
# Short episodes so that even HalfCheetah (1000-step episodes) ends a few within TINY.
SHORT_EPISODES = ["env.max_episode_steps=60"]


def compose_config(overrides: list[str]) -> DictConfig:
    """The experiment config as ``python -m sacpipe.main OVERRIDES`` composes it."""
    register_configs()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def run_module(module: str, args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``python -m module args`` as a user would, from the repository root."""
    env = dict(os.environ, HYDRA_FULL_ERROR="0", WANDB_SILENT="true", MUJOCO_GL="egl")
    env.pop("WANDB_MODE", None)
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def train_cli(run_dir: Path, overrides: list[str], timeout: float = 300) -> dict:
    """Train through the CLI into ``run_dir``; assert success and return summary.json."""
    proc = run_module("sacpipe.main", [*overrides, f"hydra.run.dir={run_dir}"], timeout=timeout)
    assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr[-4000:]}"
    return json.loads((run_dir / "summary.json").read_text())


def train_inprocess(run_dir: Path, overrides: list[str]) -> dict:
    """What ``python -m sacpipe.main OVERRIDES hydra.run.dir=RUN_DIR`` does (compose, validate,
    train), in this process: for tests about a run's outputs, without a new interpreter's ~5 s of
    imports. The CLI's own behaviour (exit codes, messages, signals) is tested through the CLI."""
    from sacpipe.trainer import train
    from sacpipe.validation import validate

    cfg = compose_config(overrides)
    validate(cfg)
    return train(cfg, run_dir)


def reseal(component_dir: Path) -> None:
    """Make a hand-edited checkpoint component verify again, as an attacker who can write the run
    folder and holds this user's checkpoint key can: its integrity record, signature and the
    manifest's file list recomputed from what is there (to test the checks behind verification)."""
    import zlib

    from sacpipe.integrity import INTEGRITY_FILE, SIGNATURE_KEY, _key, sign_record

    files = sorted(p for p in component_dir.rglob("*") if p.is_file() and p.name != INTEGRITY_FILE)
    record = {p.relative_to(component_dir).as_posix(): [p.stat().st_size, zlib.crc32(p.read_bytes())] for p in files}
    name = component_dir.name.split("-", 1)[1]
    record[SIGNATURE_KEY] = sign_record(record, name, _key(create=False))  # with the key: defence in depth
    (component_dir / INTEGRITY_FILE).write_text(json.dumps(record))
    manifest_file = component_dir.parent.parent / "manifest.json"
    manifest = json.loads(manifest_file.read_text())
    manifest["components"][name]["files"] = sorted([*(k for k in record if k != SIGNATURE_KEY), INTEGRITY_FILE])
    manifest_file.write_text(json.dumps(manifest, indent=2))


def read_scalar(run_dir: Path, name: str) -> list[tuple[int, float]]:
    """The ``(step, value)`` rows the CSV logger wrote for metric ``name``."""
    path = run_dir / "metrics" / "scalars" / f"{name}.csv"
    rows = [line.split(",") for line in path.read_text().splitlines() if line]
    return [(int(step), float(value)) for step, value in rows]


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """One tiny InvertedPendulum run, shared by the tests that only read its outputs."""
    run_dir = tmp_path_factory.mktemp("tiny_run")
    train_cli(run_dir, ["env=inverted_pendulum", *TINY])
    return run_dir


def wandb_records(path: Path) -> list:
    """The ``wandb_internal_pb2.Record`` protobufs of an offline ``run-*.wandb`` file.

    The file is a LevelDB-style log (7-byte file header, 32 KiB blocks, records of
    ``crc32 | length | type | payload``); wandb 0.31 ships no Python reader for it, so this is
    the few lines of one.
    """
    from wandb.proto import wandb_internal_pb2

    data, block, pos, pending, records = path.read_bytes(), 32768, 7, b"", []
    assert data[:4] == b":W&B", "not a wandb data file"
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is zero padding
            pos += block - pos % block
            continue
        length, kind = int.from_bytes(data[pos + 4 : pos + 6], "little"), data[pos + 6]
        payload, pos = data[pos + 7 : pos + 7 + length], pos + 7 + length
        if kind in (1, 2):  # FULL, FIRST
            pending = payload
        elif kind in (3, 4):  # MIDDLE, LAST
            pending += payload
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            records.append(record)
    return records


def wandb_history(path: Path) -> list[dict[str, float]]:
    """The history rows of an offline ``run-*.wandb`` file."""
    return [
        {(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in r.history.item}
        for r in wandb_records(path)
        if r.WhichOneof("record_type") == "history"
    ]


def pytest_collection_modifyitems(config, items):
    """Learning tests first, longest first: with two workers each gets one at the start and the
    short tests fill in around them, so the suite takes about as long as the longest test."""
    learning = [item for item in items if item.get_closest_marker("learning")]
    learning.sort(key=lambda item: "bullet" not in item.nodeid)
    items[:] = learning + [item for item in items if not item.get_closest_marker("learning")]
