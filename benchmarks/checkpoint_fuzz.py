"""Fuzz a real checkpoint: every file of it, each mutation, both load paths; a table of outcomes.

    python benchmarks/checkpoint_fuzz.py                       # HalfCheetah (default) and the pybullet pendulum
    python benchmarks/checkpoint_fuzz.py --envs halfcheetah --files 10

A short run is trained per env (two checkpoints). Then, for every file of its newest checkpoint,
each mutation is applied to a fresh copy of the run:

* ``delete``: the file removed;
* ``truncate``: cut to half its length;
* ``flip``: one byte in its middle inverted;
* ``symlink``: replaced by a symbolic link to an identical copy outside the run, its integrity
  record rewritten to match (the outside file must come through byte for byte);
* ``json-edit`` (JSON files): the first number (else string) changed and the component's CRC
  record recomputed, as an attacker without the user's checkpoint key can.

and both load paths run on it in-process: ``evaluate`` of that checkpoint (the actor, as
``sacpipe.evaluate checkpoint=CHECKPOINT`` loads it) and ``resume`` of the run (a whole
:class:`~sacpipe.trainer.Trainer`, as ``resume=RUN`` builds it, falling back to the older checkpoint). Outcomes:
``refused`` (a load error naming the file or its component), ``fell back`` (the older checkpoint
loaded, with a message naming the damaged one), ``loaded unchanged`` (a mutation that alters no
number, e.g. a manifest value that is not read), ``LOADED ALTERED`` (numbers that differ from the
pristine checkpoint's, loaded in silence: must be 0), ``ERROR`` (any other exception: must be 0), and
``OUTSIDE CHANGED`` (a byte outside the run folder changed: must be 0).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import tempfile
import time
import zlib
from collections import Counter
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sacpipe.checkpoint import (  # noqa: E402
    CheckpointLoadError,
    checkpoints_in,
    find_checkpoint,
    load_components,
)
from sacpipe.envs import make_env  # noqa: E402
from sacpipe.integrity import INTEGRITY_FILE  # noqa: E402
from sacpipe.networks import make_actor  # noqa: E402
from sacpipe.resume import resumed_config, saved_config  # noqa: E402
from sacpipe.trainer import Trainer, train  # noqa: E402
from sacpipe.validation import validate  # noqa: E402
from tests.conftest import TINY, compose_config  # noqa: E402

ENVS = {
    "halfcheetah": ["env=halfcheetah", "env.max_episode_steps=60"],
    "inverted_pendulum_bullet": ["env=inverted_pendulum_bullet"],
}
MUTATIONS = ("delete", "truncate", "flip", "symlink", "json-edit")
GROUPS = {"env", "alpha", "loss", "logger", "schedule"}


def digest(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()


def first_leaf(node, change):
    """Change the first number (else string) of a JSON value in place; True when something changed."""
    stack, strings = [node], []
    while stack:
        value = stack.pop(0)
        items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
        for key, leaf in items:
            if isinstance(leaf, bool):
                continue
            if isinstance(leaf, int | float):
                value[key] = change(leaf)
                return True
            if isinstance(leaf, str):
                strings.append((value, key))
            else:
                stack.append(leaf)
    if strings:
        value, key = strings[0]
        value[key] = value[key] + "x"
        return True
    return False


def recompute_crc(component: Path, rel: str, source: Path | None = None) -> None:
    """Rewrite the CRC record of ``component/rel`` from ``source``'s bytes (its own by default)."""
    record_file = component / INTEGRITY_FILE
    record = json.loads(record_file.read_text())
    data = (source or component / rel).read_bytes()
    record[rel] = [len(data), zlib.crc32(data)]
    record_file.write_text(json.dumps(record))


def mutate(checkpoint: Path, rel: str, mutation: str, outside_dir: Path) -> tuple[bool, Path | None]:
    """Apply ``mutation`` to ``checkpoint/rel``: ``(applied, the outside file a symlink points at)``."""
    path = checkpoint / rel
    component = checkpoint / "/".join(rel.split("/")[:2]) if rel.startswith("components/") else None
    inner = "/".join(rel.split("/")[2:])
    rerecord = component is not None and path.name != INTEGRITY_FILE
    if mutation == "delete":
        path.unlink()
    elif mutation == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif mutation == "flip":
        data = bytearray(path.read_bytes())
        if not data:
            return False, None
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    elif mutation == "symlink":
        outside = outside_dir / f"outside-{path.name}"
        shutil.copyfile(path, outside)
        path.unlink()
        path.symlink_to(outside)
        if rerecord:
            recompute_crc(component, inner, outside)
        return True, outside
    elif mutation == "json-edit":
        value = json.loads(path.read_text())
        if not first_leaf(value, lambda x: x * 2 + 1):
            return False, None
        path.write_text(json.dumps(value))
        if rerecord:
            recompute_crc(component, inner)
    return True, None


def actor_state(run_dir: Path, checkpoint: Path) -> dict[str, torch.Tensor]:
    cfg = saved_config(checkpoint)
    env = make_env(cfg.env)
    actor = make_actor(cfg.network, env.observation_spec, env.action_spec)
    env.close()
    load_components(checkpoint, {"actor": actor})
    return {k: v.clone() for k, v in actor.state_dict().items()}


def trainer_state(run_dir: Path, checkpoint: Path) -> dict:
    cfg = resumed_config(checkpoint, compose_config([]), [], GROUPS)
    validate(cfg)
    trainer = Trainer(cfg, run_dir, checkpoint)
    state = {
        "loss": {k: v.clone() for k, v in trainer.loss.state_dict().items()},
        "optimizer": repr(trainer.updater.optimizer.state_dict()),
        "run_state": json.dumps(trainer.state, sort_keys=True, default=str),
        "buffer": trainer.buffer[: len(trainer.buffer)].to_dict() if len(trainer.buffer) else {},
        "config": json.dumps(dict(cfg), sort_keys=True, default=str),
        "schedule": repr(trainer.schedule.state_dict()),
    }
    trainer.close()
    return state


def same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
    return a == b


def outcome(load, run_dir: Path, given: Path, newest: Path, rel: str, pristine) -> str:
    notes: list[str] = []
    named = {Path(rel).name, Path(rel).parent.name, rel.split("/")[1] if rel.startswith("components/") else rel}
    try:
        checkpoint = find_checkpoint(given, warn=notes.append)
        if checkpoint != newest:
            ok = any(newest.name in n and any(x in n for x in named) for n in notes)
            return "fell back" if ok else "fell back, damage not named"
        loaded = load(run_dir, checkpoint)
    except CheckpointLoadError as err:
        return "refused" if any(x in str(err) for x in named) else f"refused, not named: {str(err)[:120]}"
    except Exception as err:
        return f"ERROR {type(err).__name__}: {str(err)[:120]}"
    return "loaded unchanged" if same(loaded, pristine) else "LOADED ALTERED"


def fuzz_env(name: str, overrides: list[str], work: Path, max_files: int | None) -> list[tuple]:
    pristine_run = work / f"{name}-pristine"
    cfg = compose_config([*overrides, *TINY])  # the suite's tiny run: every part, two checkpoints
    validate(cfg)
    train(cfg, pristine_run)
    newest = checkpoints_in(pristine_run / "checkpoints")[-1]
    files = sorted(p.relative_to(newest).as_posix() for p in newest.rglob("*") if p.is_file())
    if max_files:
        step = max(1, len(files) // max_files)
        files = files[::step][:max_files]
    pristine = {"evaluate": actor_state(pristine_run, newest), "resume": trainer_state(pristine_run, newest)}
    loaders = {"evaluate": actor_state, "resume": trainer_state}
    rows = []
    for rel in files:
        for mutation in MUTATIONS:
            if mutation == "json-edit" and not rel.endswith(".json"):
                continue
            for path_name, load in loaders.items():
                case = work / "case"
                shutil.rmtree(case, ignore_errors=True)
                shutil.copytree(pristine_run, case, symlinks=True)
                outside_dir = work / "outside"
                shutil.rmtree(outside_dir, ignore_errors=True)
                outside_dir.mkdir()
                target = case / "checkpoints" / newest.name
                applied, outside = mutate(target, rel, mutation, outside_dir)
                if not applied:  # an empty file to flip, a JSON file with nothing to edit
                    continue
                before = digest(outside) if outside else None
                given = case if path_name == "resume" else target  # resume=RUN; evaluate checkpoint=CHECKPOINT
                result = outcome(load, case, given, target, rel, pristine[path_name])
                if outside is not None and digest(outside) != before:
                    result = "OUTSIDE CHANGED"
                rows.append((name, rel, mutation, path_name, result))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default=",".join(ENVS), help="comma-separated: " + ", ".join(ENVS))
    parser.add_argument("--files", type=int, default=None, help="fuzz about this many files per checkpoint")
    args = parser.parse_args()
    torch.set_num_threads(1)
    start = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory(prefix="sacpipe-fuzz-") as tmp:
        for name in args.envs.split(","):
            rows += fuzz_env(name, ENVS[name], Path(tmp), args.files)
    bad = [r for r in rows if r[-1].startswith(("LOADED ALTERED", "ERROR", "OUTSIDE", "refused, not", "fell back, "))]
    for row in bad:
        print("  ".join(row))
    counts = Counter((r[0], r[2], r[-1].split(":")[0]) for r in rows)
    kinds = sorted({k[2] for k in counts})
    print(
        f"\n{len(rows)} cases ({len({(r[0], r[1]) for r in rows})} files x mutations x 2 load paths) "
        f"in {time.perf_counter() - start:.0f} s\n"
    )
    print("| env | mutation | " + " | ".join(kinds) + " |")
    print("|---|---|" + "---|" * len(kinds))
    for env in args.envs.split(","):
        for mutation in MUTATIONS:
            cells = [str(counts.get((env, mutation, k), 0)) for k in kinds]
            print(f"| {env} | {mutation} | " + " | ".join(cells) + " |")
    totals = Counter(r[-1].split(":")[0] for r in rows)
    print("\ntotals: " + ", ".join(f"{k} {v}" for k, v in sorted(totals.items())))
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
