"""Wrong inputs of every kind end in one line saying what is wrong and what to do, exit status 2,
never a traceback, and leave the run as it was.

Values the libraries underneath would choke on (a seed numpy refuses, a thread count that crashes
torch, networks or a buffer larger than memory, env arguments the env refuses), paths of the wrong
kind (a file for a folder, an unwritable place), run files cut short (summary.json, config.yaml,
a metric CSV, Hydra's overrides.yaml) read by resume, report and plot, and evaluate's own keys.
Most are checked in-process, before any env is built; the few that only the CLI can show (Hydra
making the output folder, evaluate's keys) run it.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from sacpipe.config import ConfigError
from sacpipe.envs import EnvError, make_env
from sacpipe.plot import main as plot_main
from sacpipe.report import main as report_main
from sacpipe.resume import finished
from sacpipe.validation import validate

from ..conftest import TINY, compose_config, run_module


@pytest.mark.parametrize(
    ("overrides", "key", "hint"),
    [
        (["seed=4294967296"], "seed", "4294967295"),  # np.random.seed raised ValueError
        (["threads=100000"], "threads", "1024"),  # torch's thread pool: SIGSEGV
        (["env=halfcheetah", "+env.kwargs.forward_reward_weight=nan"], "env.kwargs.forward_reward_weight", "not NaN"),
        (["env=hopper", "+env.kwargs.healthy_z_range=[nan,inf]"], "env.kwargs.healthy_z_range[0]", "not NaN"),
        (["logger=wandb", "logger.project=a/b"], "logger.project", "a name wandb takes (UsageError: Invalid project"),
        (["network.scale_mapping=foo"], "network.scale_mapping", "biased_softplus_{bias}"),  # NotImplementedError
        (["network.scale_mapping=biased_softplus_0"], "network.scale_mapping", "above its min_val"),  # std: its floor
    ],
)
def test_values_the_libraries_refuse_are_refused_first(overrides, key, hint):
    with pytest.raises(ConfigError) as err:
        validate(compose_config(overrides))
    assert err.value.key == key and hint in str(err.value)


@pytest.mark.parametrize(
    ("kwarg", "instead"),
    [
        ("max_episode_steps=5", "env.max_episode_steps=N"),  # the lean collector's gym.make failed after the prefill
        ("render_mode=human", "eval.video=true"),
    ],
)
def test_env_kwargs_that_sacpipe_sets_itself_are_refused_with_the_key_that_sets_them(kwarg, instead):
    with pytest.raises(ConfigError) as err:
        validate(compose_config(["env=inverted_pendulum", f"+env.kwargs.{kwarg}"]))
    assert err.value.key == f"env.kwargs.{kwarg.partition('=')[0]}" and instead in str(err.value)


def test_env_kwargs_the_env_refuses_name_the_kwarg():
    cfg = compose_config(["env=halfcheetah", "+env.kwargs.nope=1"]).env
    with pytest.raises(EnvError, match=r"HalfCheetah-v5 cannot be made with nope=1: TypeError.*env.kwargs"):
        make_env(cfg)


def test_env_kwargs_that_fail_the_first_reset_name_the_kwarg():
    cfg = compose_config(["env=halfcheetah", "+env.kwargs.reset_noise_scale=-5"]).env  # made, then numpy refuses
    with pytest.raises(EnvError, match=r"made with reset_noise_scale=-5 fails at its first reset: ValueError: high"):
        make_env(cfg, seed=0)


@pytest.mark.parametrize(
    ("kwarg", "takes"),
    [
        ("forward_reward_weight=abc", "a float"),  # gymnasium made this env and failed at its first step
        ("forward_reward_weight=true", "a float"),
        ("frame_skip=2.5", "an int"),
        ("exclude_current_positions_from_observation=1", "a bool"),
        ("xml_file=3", "a str"),
    ],
)
def test_env_kwargs_of_a_type_the_constructor_does_not_take_are_refused_when_the_env_is_made(kwarg, takes):
    cfg = compose_config(["env=halfcheetah", f"+env.kwargs.{kwarg}"]).env
    key = kwarg.split("=")[0]
    with pytest.raises(EnvError, match=rf"env\.kwargs\.{key}=.*HalfCheetah-v5 takes {takes} here \(its default"):
        make_env(cfg)


@pytest.mark.parametrize(
    ("env_id", "kwarg"),
    [
        ("MountainCarContinuous-v0", "goal_velocity=0.1"),  # unannotated, its default the int 0
        ("Ant-v5", "main_body=torso"),  # annotated int | str: not checked here
        ("Pendulum-v1", "g=9.81"),
    ],
)
def test_env_kwargs_the_constructor_takes_by_a_looser_type_than_its_default_are_not_refused(env_id, kwarg):
    from sacpipe.envs import check_kwargs

    key, value = kwarg.split("=")
    cfg = compose_config(["env=gym", f"env.id={env_id}", f"+env.kwargs.{kwarg}"]).env
    check_kwargs(cfg.id, dict(cfg.kwargs))
    assert str(cfg.kwargs[key]) == value


def test_an_env_whose_dependency_is_missing_is_refused_in_one_line():
    pytest.importorskip("gymnasium")
    try:
        import Box2D  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("Box2D is installed: LunarLander can be made")
    cfg = compose_config(["env=gym", "env.id=LunarLanderContinuous-v3", "+env.kwargs.gravity=-9.0"]).env
    with pytest.raises(EnvError, match=r"LunarLanderContinuous-v3 cannot be made with .*DependencyNotInstalled"):
        make_env(cfg)


def test_env_kwargs_of_types_the_constructor_takes_make_the_env():
    # Hydra reads 2 as an int, which a float parameter takes; untyped or dict parameters are the env's to check.
    cfg = compose_config(
        [
            "env=halfcheetah",
            "+env.kwargs.forward_reward_weight=2",
            "+env.kwargs.frame_skip=4",
            "+env.kwargs.default_camera_config={distance:3.0}",
        ]
    ).env
    env = make_env(cfg)
    try:
        assert env.base_env._env.unwrapped.frame_skip == 4
        assert env.base_env._env.unwrapped._forward_reward_weight == 2
    finally:
        env.close()


@pytest.mark.parametrize(
    ("overrides", "key"),
    [(["network.hidden_sizes=[30000,30000]"], "network.hidden_sizes"), (["buffer.size=2000000000"], "buffer.size")],
)
def test_networks_or_buffer_larger_than_memory_are_refused_before_allocating(overrides, key, monkeypatch):
    import sacpipe.device
    from sacpipe.trainer import Trainer

    # 8 GiB: 30000-wide networks need ~45 GB to train, 2e9 HalfCheetah transitions 311 GB.
    monkeypatch.setattr(sacpipe.device, "memory_bytes", lambda device: 8 * 1024**3)
    cfg = compose_config(["env=halfcheetah", *TINY, *overrides])
    validate(cfg)
    with pytest.raises(ConfigError) as err:
        Trainer(cfg, Path("/nonexistent/never/written"))
    assert err.value.key == key and "8.0 GB of memory here" in str(err.value)


@pytest.mark.parametrize(("free_gb", "warned"), [(1, True), (64, False)])
def test_a_buffer_that_fits_in_memory_but_not_in_what_is_free_is_warned_of(free_gb, warned, monkeypatch, capsys):
    import sacpipe.device
    from sacpipe.envs import make_env

    # 10M HalfCheetah transitions: 1.6 GB, under the 8 GiB the machine has, over the 1 GiB free.
    monkeypatch.setattr(sacpipe.device, "memory_bytes", lambda device: 8 * 1024**3)
    monkeypatch.setattr(sacpipe.device, "available_bytes", lambda device: free_gb * 1024**3)
    cfg = compose_config(["env=halfcheetah", *TINY, "buffer.size=10000000"])
    env = make_env(cfg.env)
    try:
        sacpipe.device.check_memory(cfg, env.observation_spec, env.action_spec, torch.device("cpu"))
    finally:
        env.close()
    err = capsys.readouterr().err
    assert ("1.6 GB when its buffer is full (buffer.size=10,000,000), and 1.0 GB" in err) is warned, err


def test_free_memory_is_read_from_the_kernel():
    import sacpipe.device

    free = sacpipe.device.available_bytes(torch.device("cpu"))
    assert free is not None and 0 < free <= sacpipe.device.memory_bytes(torch.device("cpu"))


@pytest.fixture
def damaged_run(tiny_run: Path, tmp_path: Path):
    """A copy of the tiny run with one file cut short (``damage(name, keep_bytes)``)."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)

    def damage(name: str, keep: int = 10) -> Path:
        path = run / name
        path.write_bytes(path.read_bytes()[:keep])
        return run

    return damage


def test_resume_of_a_run_whose_summary_is_cut_short_goes_on(damaged_run, capsys):
    run = damaged_run("summary.json")
    assert finished(run, compose_config(["total_steps=240"])) is None  # not taken as finished, nor a crash
    assert "summary.json is damaged; it is written again" in capsys.readouterr().err


def cli_exit(main, args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(args)
    err = capsys.readouterr().err
    assert exit_.value.code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_report_names_a_damaged_summary(damaged_run, capsys):
    run = damaged_run("summary.json")
    assert "summary.json is damaged" in cli_exit(report_main, [str(run)], capsys)


def test_report_names_damaged_hydra_overrides(damaged_run, capsys):
    run = damaged_run("summary.json", 10**9)
    (run / ".hydra").mkdir(exist_ok=True)
    (run / ".hydra" / "overrides.yaml").write_text("- a=1\n- [b\n")  # an edit cut short
    assert "overrides.yaml is damaged" in cli_exit(report_main, [str(run)], capsys)


def test_plot_names_a_damaged_config(damaged_run, capsys):
    run = damaged_run("config.yaml", 10**9)
    (run / "config.yaml").write_text("env: [\n")  # not YAML: an edit cut short
    assert "config.yaml is damaged" in cli_exit(plot_main, [str(run)], capsys)


def test_plot_names_a_damaged_metric_row(damaged_run, capsys):
    run = damaged_run("config.yaml", 10**9)
    csv = run / "metrics" / "scalars" / "episode" / "return.csv"
    rows = csv.read_text().splitlines()
    csv.write_text("\n".join([rows[0], "12,3x", *rows[1:]]) + "\n")
    assert "return.csv, line 2" in cli_exit(plot_main, [str(run)], capsys)


def test_plot_labels_a_run_whose_config_lost_its_nodes(damaged_run, tmp_path):
    run = damaged_run("config.yaml", 10)  # "env:\n  nam": still a mapping, its env node a string
    plot_main([str(run), "--out", str(tmp_path / "figures")])
    assert (tmp_path / "figures" / "return.png").is_file()


def test_plot_reads_a_metric_whose_last_row_was_cut_short(damaged_run, tmp_path):
    run = damaged_run("config.yaml", 10**9)
    csv = run / "metrics" / "scalars" / "episode" / "return.csv"
    full = csv.read_text()
    csv.write_text(full[: full.rindex(",") + 1])  # killed while writing its last row
    plot_main([str(run), "--out", str(tmp_path / "figures")])
    assert (tmp_path / "figures" / "return.png").is_file()


@pytest.mark.parametrize("main", [report_main, plot_main], ids=["report", "plot"])
def test_out_onto_a_file_is_refused(main, tiny_run: Path, tmp_path: Path, capsys):
    target = tmp_path / "a_file"
    target.write_text("x")
    assert "a_file" in cli_exit(main, [str(tiny_run), "--out", str(target)], capsys)
    assert target.read_text() == "x"


def test_report_window_below_one_is_refused(tiny_run: Path, capsys):
    with pytest.raises(SystemExit) as exit_:
        report_main([str(tiny_run), "--window", "0"])
    assert exit_.value.code == 2 and "--window=0" in capsys.readouterr().err


def test_folders_that_cannot_be_made_are_refused_in_one_line(tmp_path: Path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for args, expected in [
        ([f"resume={a_file}"], "no sacpipe run at"),  # Hydra made RUN/resumes/<time> inside the file
        ([f"hydra.run.dir={a_file}"], "cannot make this folder (File exists)"),
        ([f"hydra.run.dir={a_file / 'run'}"], "cannot make this folder (Not a directory)"),
        # A script's resume=$RUN with RUN unset: before, a new run from scratch, status 0.
        (["resume=", f"hydra.run.dir={tmp_path / 'fresh'}"], "resume= names no run"),
    ]:
        proc = run_module("sacpipe.main", ["env=inverted_pendulum", *args], timeout=120)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        assert expected in proc.stderr
    assert a_file.read_text() == "x" and not (tmp_path / "fresh").exists()


def test_evaluate_refuses_its_bad_values_in_one_line(tiny_run: Path):
    for args, expected in [
        (["seed=-1"], "seed=-1 is not allowed"),
        (["device=nope"], "device='nope' is not allowed"),
        (["episodes=0"], "episodes=0 is not allowed"),
        (["max_episode_steps=-1"], "max_episode_steps=-1 is not allowed: an integer >= 1"),
        (["video=true", "video_width=0"], "video_width=0 is not allowed"),
        (["video_format=avi"], "video_format='avi' is not allowed: one of mp4, gif"),
        (
            ["video=true", "video_steps=0"],
            "video_steps=0 is not allowed: an integer >= 1, or null for the whole episode",
        ),
    ]:
        proc = run_module("sacpipe.evaluate", [f"checkpoint={tiny_run}", *args], timeout=120)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        assert expected in proc.stderr


@pytest.mark.parametrize(
    ("arg", "expected"),
    [
        ("episodes=abc", "Value 'abc' of type 'str' could not be converted to Integer"),
        ("video=maybe", "Value 'maybe' is not a valid bool"),  # was truthy: it recorded a video
        ("video_steps=1.5", "could not be converted to Integer"),
        ("vidoe=true", "Key 'vidoe' not in 'EvaluateConfig'"),
    ],
)
def test_evaluate_types_are_checked_by_its_schema(arg, expected):
    from hydra import compose, initialize_config_dir
    from hydra.errors import ConfigCompositionException

    from sacpipe.schemas import register_configs

    from ..conftest import CONF_DIR

    register_configs()
    with (
        initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"),
        pytest.raises(ConfigCompositionException) as err,
    ):
        compose(config_name="evaluate", overrides=["checkpoint=x", arg])
    assert expected in str(err.value.__cause__ or err.value)


def test_evaluate_refuses_a_type_error_before_anything_is_loaded(tiny_run: Path):
    proc = run_module("sacpipe.evaluate", [f"checkpoint={tiny_run}", "video=maybe"], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [
        "sacpipe: invalid config: video=maybe is not allowed: Value 'maybe' is not a valid bool (type str)"
    ]
    assert "return" not in proc.stdout  # no episode was run


def test_evaluate_with_a_renderer_mujoco_refuses(tiny_run: Path):
    import os
    import subprocess
    import sys

    from ..conftest import ROOT

    env = dict(os.environ, MUJOCO_GL="nope", HYDRA_FULL_ERROR="0")
    proc = subprocess.run(
        [sys.executable, "-m", "sacpipe.evaluate", f"checkpoint={tiny_run}", "video=true"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "MUJOCO_GL: nope: unset it" in proc.stderr
