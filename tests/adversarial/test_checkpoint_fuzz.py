"""The checkpoint fuzzer (benchmarks/checkpoint_fuzz.py) on a few files of a tiny run: every
mutation ends in a refusal naming the file or a fallback that says so; nothing altered loads, no
other error, nothing outside the run changes. The whole table: docs/RESUMING.md."""

from __future__ import annotations

import importlib.util

from ..conftest import ROOT

spec = importlib.util.spec_from_file_location("checkpoint_fuzz", ROOT / "benchmarks" / "checkpoint_fuzz.py")
fuzz = importlib.util.module_from_spec(spec)
spec.loader.exec_module(fuzz)


def test_every_mutation_is_refused_or_falls_back_with_a_message(tmp_path):
    rows = fuzz.fuzz_env("inverted_pendulum", ["env=inverted_pendulum"], tmp_path, max_files=5)
    assert {r[2] for r in rows} == set(fuzz.MUTATIONS)  # each mutation was tried
    assert {r[3] for r in rows} == {"evaluate", "resume"}
    outcomes = {r[-1] for r in rows}
    assert outcomes <= {"refused", "fell back"}, [r for r in rows if r[-1] not in ("refused", "fell back")]
