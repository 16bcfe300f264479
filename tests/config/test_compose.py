"""Every option of every config group composes, validates and builds its objects."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from sacpipe.trainer import Trainer
from sacpipe.validation import validate

from ..conftest import CONF_DIR, TINY, compose_config

GROUPS = ("env", "alpha", "loss", "logger", "schedule")
EXTRA = {"env=gym": ["env.id=Pendulum-v1"]}


def group_options() -> list[str]:
    found = [f"{g}={p.stem}" for g in GROUPS for p in sorted((CONF_DIR / g).glob("*.yaml"))]
    assert len(found) >= 10, found
    return found


def test_defaults_are_sac_v2_with_the_halfcheetah_learning_rates():
    cfg = compose_config([])
    assert (cfg.env.id, cfg.alpha.mode, cfg.loss.name, cfg.logger.name) == ("HalfCheetah-v5", "auto", "twin_q", "csv")
    assert cfg.buffer.size == 1_000_000 and cfg.buffer.batch_size == 256
    assert list(cfg.network.hidden_sizes) == [256, 256] and cfg.network.activation == "relu"
    assert cfg.loss.gamma == 0.99 and cfg.loss.tau == 0.005
    assert cfg.optim.actor_lr == cfg.optim.critic_lr == 1e-3 and cfg.alpha.lr == 3e-4
    assert (cfg.prefill.episodes, cfg.prefill.steps) == (10, 1000)
    assert cfg.total_steps == 1_000_000 and cfg.alpha.init == 1.0 and cfg.alpha.target_entropy is None


def test_plain_halfcheetah_trains_as_the_tuned_preset():
    from sacpipe.resume import changed_keys

    plain = compose_config(["env=halfcheetah", "alpha=auto"])
    preset = compose_config(["experiment=halfcheetah"])
    # The same experiment (changed_keys skips the budget, eval and checkpoint keys, which differ).
    assert changed_keys(plain, preset) == []
    assert (plain.total_steps, preset.total_steps) == (1_000_000, 300_000)
    assert {k: v for k, v in preset.eval.items()} == {
        "every": 10_000,
        "episodes": 5,
        "max_episode_steps": None,
        "target_return": None,
        "video": False,
        "video_every": 10,
    }


@pytest.mark.parametrize("sweep", ["paper", "study_small_fixed", "study_small_auto"])
def test_study_sweeps_use_the_studys_settings(sweep: str):
    cfg = compose_config([f"+sweeps={sweep}"])
    assert cfg.optim.actor_lr == cfg.optim.critic_lr == 3e-4
    assert (cfg.prefill.episodes, cfg.prefill.steps) == (50, 500) and cfg.loss.name == "value_sac"


@pytest.mark.parametrize("option", group_options())
def test_group_option_composes_and_instantiates(option, tmp_path: Path):
    cfg = compose_config([option, *EXTRA.get(option, []), *TINY])
    group, name = option.split("=")
    assert (cfg.alpha.mode if group == "alpha" else cfg[group].name) == name
    validate(cfg)
    trainer = Trainer(cfg, tmp_path)
    try:
        assert trainer.actor is not None and trainer.loss is not None
        assert len(trainer.logger.backends) == len(cfg.logger.backends)
    finally:
        trainer.close()


@pytest.mark.parametrize("path", sorted((CONF_DIR / "experiment").glob("*.yaml")), ids=lambda p: p.stem)
def test_experiment_preset_composes(path: Path):
    cfg = compose_config([f"experiment={path.stem}"])
    validate(cfg)
    assert cfg.total_steps != compose_config([]).total_steps  # the preset's own budget took effect


def test_schema_rejects_unknown_keys_and_wrong_types():
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException):
        compose_config(["alpha=fixed", "alpha.init=0.1"])  # init is auto-only
    with pytest.raises(ConfigCompositionException):
        compose_config(["total_steps=abc"])


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("+total_step=3000", "total_step=3000 is not allowed: no such key; did you mean total_steps?"),
        ("+alpha.value=0.2", "alpha.value=0.2 is not allowed: a key of alpha=fixed, not of the chosen alpha=auto"),
        ("+buffer.sise=3", "buffer has no such key; did you mean buffer.size?"),
        ("+batch_size=64", "did you mean buffer.batch_size?"),
        ("+schedule.sessions.0.epsiodes=3", "did you mean schedule.sessions[0].episodes?"),
    ],
)
def test_a_key_the_schema_lacks_is_refused_also_with_plus(override: str, message: str):
    from sacpipe.config import ConfigError

    with pytest.raises(ConfigError) as refused:
        validate(compose_config([override]))
    assert message in str(refused.value)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            ["alpha=auto", "alpha.value=2"],
            "a key of alpha=fixed, not of the chosen alpha=auto (give alpha=fixed instead)",
        ),
        (["alpha.value=2"], "a key of alpha=fixed, not of the alpha chosen (give alpha=fixed)"),
        (
            ["alpha=fixed", "alpha.init=0.1"],
            "a key of alpha=auto, not of the chosen alpha=fixed (give alpha=auto instead)",
        ),
        (["alpha=fixed", "alpha.valu=2"], "alpha has no such key; did you mean alpha.value?"),  # the chosen one's key
    ],
)
def test_a_key_of_another_option_names_that_option_also_without_plus(overrides: list[str], message: str):
    """Hydra's own refusal ("Could not override"), as the CLI words it."""
    from hydra.errors import ConfigCompositionException

    from sacpipe.cli import composition_error
    from sacpipe.config import Config

    with pytest.raises(ConfigCompositionException) as refused:
        compose_config(overrides)
    assert message in composition_error(refused.value, Config, ["sacpipe.main", *overrides])


def test_a_config_without_groups_names_no_option_of_the_main_configs_groups():
    from sacpipe.config import EvaluateConfig
    from sacpipe.validation import unknown_key_error

    assert "alpha=" not in str(unknown_key_error("alpha.value", "2", EvaluateConfig))  # evaluate has no alpha


def test_free_form_env_kwargs_take_new_keys_and_a_typo_of_them_is_refused():
    from sacpipe.config import ConfigError

    cfg = compose_config(["+env.kwargs.forward_reward_weight=2"])
    validate(cfg)
    assert cfg.env.kwargs == {"forward_reward_weight": 2}
    with pytest.raises(ConfigError, match=r"did you mean env\.kwargs\?"):
        validate(compose_config(["+env.kwarg.forward_reward_weight=2"]))


def test_schemas_are_not_offered_as_group_options():
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from sacpipe.schemas import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        for group in GROUPS:
            assert loader.get_group_options(group) == sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def test_paper_schedules_are_the_studys():
    fixed = compose_config(["schedule=paper_fixed"]).schedule.sessions
    assert [(s.episodes, s.max_episode_steps, s.reset_alpha) for s in fixed] == [
        (500, 1000, False),
        (5000, 30, False),
        (5000, 30, False),
    ]
    auto = compose_config(["schedule=paper_auto"]).schedule.sessions
    assert [(s.episodes, s.max_episode_steps, s.reset_alpha) for s in auto] == [
        (500, 1000, True),
        (5000, 100, True),
        (1000, 500, True),
    ]


@pytest.mark.parametrize(
    ("overrides", "alpha", "schedule"),
    [
        ([], "auto", "paper_auto"),  # Figure 6
        (["alpha=fixed"], "fixed", "paper_fixed"),  # Figure 4, not Figure 6's sessions with a fixed α
        (["alpha=fixed", "schedule=single"], "fixed", "single"),
        (["schedule=single"], "auto", "single"),
    ],
)
def test_the_study_preset_takes_the_sessions_of_its_alpha(overrides: list[str], alpha: str, schedule: str):
    cfg = compose_config(["experiment=study", *overrides])
    assert (cfg.alpha.mode, cfg.schedule.name, cfg.loss.name, cfg.optim.actor_lr) == (
        alpha,
        schedule,
        "value_sac",
        3e-4,
    )
    assert (cfg.prefill.episodes, cfg.prefill.steps, cfg.total_steps) == (50, 500, 1_525_000)


def test_alpha_options_carry_only_their_own_fields():
    auto, fixed = compose_config(["alpha=auto"]).alpha, compose_config(["alpha=fixed"]).alpha
    assert set(OmegaConf.to_container(auto)) == {"mode", "init", "target_entropy", "lr"}
    assert set(OmegaConf.to_container(fixed)) == {"mode", "value"}


@pytest.mark.parametrize("name", ["paper_fixed", "paper_auto"])
def test_small_schedules_are_the_studys_with_a_tenth_of_the_episodes(name: str):
    full = compose_config([f"schedule={name}"]).schedule.sessions
    small = compose_config([f"schedule={name}_small"]).schedule.sessions
    assert [(s.episodes // 10, s.max_episode_steps, s.reset_alpha) for s in full] == [
        (s.episodes, s.max_episode_steps, s.reset_alpha) for s in small
    ]


@pytest.mark.parametrize("overrides", [[], ["alpha=fixed", "loss=value_sac", "schedule=paper_auto"]])
def test_a_config_saved_before_a_key_existed_reads_as_its_default(overrides: list[str]):
    from sacpipe.resume import changed_keys
    from sacpipe.schemas import with_schema_defaults

    composed = compose_config(overrides)
    current = OmegaConf.to_container(composed, resolve=True)
    old = copy.deepcopy(current)  # as an older sacpipe wrote it: without these keys
    del old["eval"]["target_return"], old["alpha"][list(old["alpha"])[-1]]
    old["network"]["critic_dtype"] = old["network"]["actor_dtype"] = "float32"  # keys sacpipe retired since
    upgraded = with_schema_defaults(old)
    assert OmegaConf.to_container(upgraded) == current  # the defaults, and nothing of another option
    assert changed_keys(upgraded, composed) == []  # a sweep job continues such a run
    fewer = compose_config([*overrides, "network.hidden_sizes=[64]"])
    assert [k.split(" ")[0] for k in changed_keys(upgraded, fewer)] == ["network.hidden_sizes"]
    # eval's keys may change as a run goes on, but not the length of its evaluation episodes
    other_eval = compose_config([*overrides, "eval.every=999", "eval.max_episode_steps=1000"])
    assert [k.split(" ")[0] for k in changed_keys(upgraded, other_eval)] == ["eval.max_episode_steps"]


def test_a_run_that_used_a_retired_setting_is_refused_by_name():
    from sacpipe.config import ConfigError
    from sacpipe.schemas import with_schema_defaults

    old = OmegaConf.to_container(compose_config([]), resolve=True)
    old["network"]["critic_dtype"] = "bfloat16"
    with pytest.raises(ConfigError, match=r"network.critic_dtype='bfloat16' is not allowed: 'float32' only: bfloat16"):
        with_schema_defaults(old)
