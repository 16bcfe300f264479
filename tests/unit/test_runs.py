"""Reading runs back (sacpipe.runs): which folders are runs, their settings, the overrides that name
a setting, and the labels that tell runs apart; on folders written by hand, no training."""

from __future__ import annotations

from pathlib import Path

import pytest
from omegaconf import OmegaConf

from sacpipe.rundir import (
    ASIDE_DIR,
    CONFIG_FILE,
    CSV_DIR,
    HYDRA_DIR,
    HYDRA_FILE,
    OVERRIDES_FILE,
    RESUMES_DIR,
    SUMMARY_FILE,
    set_aside,
)
from sacpipe.runs import (
    EXCLUDE_KEYS,
    PACKAGE_CONFIG,
    NoRunsError,
    RunFileError,
    find_runs,
    labels,
    read_scalar,
    task_overrides,
)

from ..fake_runs import write_csv

OVERRIDES = ["env=hopper", "seed=3", "loss=value_sac", "threads=1", "+sweeps=alpha"]


def hydra_record(run: Path, overrides: list[str], exclude_keys: list[str] | None = None) -> Path:
    """A run folder with Hydra's record of its command: its overrides and, if given, the
    ``override_dirname.exclude_keys`` its hydra.yaml held."""
    (run / HYDRA_DIR).mkdir(parents=True)
    (run / HYDRA_DIR / OVERRIDES_FILE).write_text("".join(f"- {o}\n" for o in overrides))
    if exclude_keys is not None:
        record = OmegaConf.create({"hydra": {"job": {"config": {"override_dirname": {"exclude_keys": exclude_keys}}}}})
        OmegaConf.save(record, run / HYDRA_DIR / HYDRA_FILE)
    return run


def test_overrides_are_filtered_by_the_runs_own_hydra_record(tmp_path: Path):
    run = hydra_record(tmp_path / "run", OVERRIDES, exclude_keys=["loss", "+sweeps"])
    assert task_overrides(run) == ["env=hopper", "seed=3", "threads=1"]


def test_a_run_without_hydra_yaml_is_filtered_by_the_packages_config(tmp_path: Path):
    run = hydra_record(tmp_path / "run", OVERRIDES)
    excluded = set(OmegaConf.select(OmegaConf.load(PACKAGE_CONFIG), EXCLUDE_KEYS))
    assert {"seed", "threads", "+sweeps"} <= excluded and "loss" not in excluded and "env" not in excluded
    assert task_overrides(run) == ["env=hopper", "loss=value_sac"]
    assert task_overrides(tmp_path) is None  # no Hydra record: no overrides known


def test_a_damaged_hydra_yaml_is_named(tmp_path: Path):
    run = hydra_record(tmp_path / "run", OVERRIDES)
    (run / HYDRA_DIR / HYDRA_FILE).write_text("hydra: [\n")
    with pytest.raises(RunFileError, match=r"hydra\.yaml is damaged"):
        task_overrides(run)


def test_find_runs_names_settings_and_skips_resume_records_and_set_aside_runs(tmp_path: Path):
    sweep = tmp_path / "sweep"
    for run in ("alpha=auto/seed0", "alpha=auto/seed1", "alpha=fixed/seed0", "single"):
        (sweep / run).mkdir(parents=True)
        (sweep / run / SUMMARY_FILE).write_text("{}")
    (sweep / "alpha=auto" / "seed0" / RESUMES_DIR / "2026-01-01_00-00-00" / HYDRA_DIR).mkdir(parents=True)
    aside = set_aside(sweep / "alpha=fixed" / "seed0", [SUMMARY_FILE])  # a stopped run's files
    assert (aside / SUMMARY_FILE).is_file() and aside.parent.name == ASIDE_DIR
    (sweep / "alpha=fixed" / "seed0" / SUMMARY_FILE).write_text("{}")  # the job's new run
    runs = find_runs(sweep)
    assert [(r.path.relative_to(sweep).as_posix(), r.setting) for r in runs] == [
        ("alpha=auto/seed0", "alpha=auto"),
        ("alpha=auto/seed1", "alpha=auto"),
        ("alpha=fixed/seed0", "alpha=fixed"),
        ("single", "single"),
    ]
    (one,) = find_runs(sweep / "single")
    assert one.setting == "single"
    (tmp_path / "empty").mkdir()
    with pytest.raises(NoRunsError, match="no runs below"):
        find_runs(tmp_path / "empty")
    with pytest.raises(NoRunsError, match="not a directory"):
        find_runs(tmp_path / "missing")


def test_a_set_aside_that_fails_leaves_the_folder_as_it_was(tmp_path: Path, monkeypatch):
    import os

    run = tmp_path / "run"
    (run / CSV_DIR).mkdir(parents=True)
    (run / CONFIG_FILE).write_text("seed: 0\n")
    (run / SUMMARY_FILE).write_text("{}")
    rename, calls = os.rename, []

    def full(src, dst):  # the second rename fails
        calls.append(src)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        rename(src, dst)

    monkeypatch.setattr(os, "rename", full)
    with pytest.raises(OSError, match="No space"):
        set_aside(run, [SUMMARY_FILE, CONFIG_FILE, CSV_DIR])
    assert sorted(p.name for p in run.iterdir()) == sorted([CONFIG_FILE, CSV_DIR, SUMMARY_FILE])


def test_a_damaged_file_is_named_when_the_run_is_read(tmp_path: Path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / SUMMARY_FILE).write_text("{")
    (run,) = find_runs(tmp_path / "run")  # discovery reads nothing
    with pytest.raises(RunFileError, match=r"summary\.json is damaged"):
        run.read("summary")


def test_labels_keep_what_not_all_share():
    a = [("env", "env=hopper"), ("loss", "loss=twin_q")]
    b = [("env", "env=hopper"), ("loss", "loss=value_sac")]
    assert labels([a, b], ["A", "B"], " ") == ["loss=twin_q", "loss=value_sac"]
    assert labels([a, a], ["A", "B"], " ") == ["A", "B"]  # nothing tells them apart: their names
    assert labels([a], ["A"], ", ") == ["env=hopper, loss=twin_q"]  # one alone keeps all
    assert labels([a, None, b], ["A", "B", "C"], " ") == ["loss=twin_q", "B", "loss=value_sac"]
    # The same text about different things is not shared.
    assert labels([[("env", "x"), ("loss", "y")], [("env", "y"), ("loss", "y")]], ["A", "B"], " ") == ["x", "y"]


def test_a_last_row_cut_short_is_dropped_even_where_it_parses(tmp_path: Path, capsys):
    path = write_csv(tmp_path, "episode/return", [(500, 66.0)])
    path.write_text(path.read_text() + "1000,7")  # "1000,77.0" when the process was killed
    for _ in range(2):
        steps, values = read_scalar(tmp_path, "episode/return")
        assert steps.tolist() == [500] and values.tolist() == [66.0]
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "'1000,7'" in err and "left out" in err  # said once
    path.write_text("")  # created and nothing written yet
    assert read_scalar(tmp_path, "episode/return")[0].tolist() == [] and capsys.readouterr().err == ""


def test_a_file_written_whole_names_itself_in_its_errors_and_leaves_nothing(tmp_path: Path):
    from sacpipe.rundir import written_whole

    (tmp_path / "a_file").write_text("x")
    target = tmp_path / "a_file" / "summary.json"  # its folder is a file: the partial cannot be made
    with pytest.raises(OSError) as err, written_whole(target) as partial:
        partial.write_text("{}")
    assert err.value.filename == str(target)  # not the hidden partial, which never existed
    good = tmp_path / "report.md"
    good.write_text("before")
    with pytest.raises(KeyboardInterrupt), written_whole(good) as partial:
        partial.write_text("half")
        raise KeyboardInterrupt
    assert good.read_text() == "before" and sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "report.md"]
