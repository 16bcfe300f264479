"""The config schemas in Hydra's ConfigStore, and the resolvers of the output layout.

:mod:`sacpipe.config` holds the dataclasses, the values each choice allows and :class:`~sacpipe.config.ConfigError`;
this module puts them together with the registered losses (:mod:`sacpipe.losses.registry`), whose
packages extend :class:`~sacpipe.config.LossConfig`: it sits above both, so that neither imports the other's user.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from sacpipe.config import (
    AutoAlphaConfig,
    Config,
    ConfigError,
    EnvConfig,
    EvaluateConfig,
    FixedAlphaConfig,
    LoggerConfig,
    ScheduleConfig,
)


def setting_name(override_dirname: str, max_length: int = 150) -> str:
    """A sweep job's setting folder: its overrides without the seed, ``default`` when none; a
    name too long for a file system keeps its first characters and a hash of the rest (the full
    overrides stay in the job's ``.hydra/overrides.yaml``)."""
    name = override_dirname.replace("/", "_") or "default"
    if len(name) > max_length:
        import hashlib

        name = f"{name[: max_length - 13]}..{hashlib.sha1(name.encode()).hexdigest()[:10]}"
    return name


def run_dir_for(resume: str | None, fresh: str) -> str:
    """Hydra's output folder for one run: ``fresh`` for a new run; for ``resume=RUN`` a folder
    inside that run (``RUN/resumes/<time>``) that holds this invocation's ``.hydra`` record, the
    run itself going on in ``RUN``. A ``resume=`` that names no folder (a file, a missing path) gets
    ``fresh``, which Hydra can create, so that sacpipe can refuse it in one line."""
    if not resume:
        return fresh
    from sacpipe.rundir import RESUMES_DIR, run_dir_of, time_folder

    run_dir = run_dir_of(resume)
    if not run_dir.is_dir():
        return fresh
    return str(time_folder(run_dir / RESUMES_DIR))


GroupSchema = type | tuple[str, dict[str, type]]


def group_schemas() -> dict[str, GroupSchema]:
    """Each config group's schema; where its options differ in keys, one per option, named by the
    group's own key (``alpha.mode``, ``loss.name``; the losses' from :mod:`sacpipe.losses.registry`).
    :func:`register_configs` stores each as ``schema_<group>[_<option>]``."""
    from sacpipe.losses.registry import losses

    return {
        "env": EnvConfig,
        "alpha": ("mode", {"auto": AutoAlphaConfig, "fixed": FixedAlphaConfig}),
        "loss": ("name", {name: entry.config for name, entry in losses().items()}),
        "logger": LoggerConfig,
        "schedule": ScheduleConfig,
    }


def group_schema(group: str, node: Mapping) -> type:
    """The schema of the option a ``group`` node holds (``alpha`` with ``mode: fixed``: FixedAlphaConfig)."""
    schema = group_schemas()[group]
    if isinstance(schema, type):
        return schema
    key, options = schema
    return options.get(node.get(key), next(iter(options.values())))


def schema_names() -> dict[str, type]:
    """The name of each schema in Hydra's ConfigStore: ``schema_config`` (the whole config), and
    ``schema_<group>`` or ``schema_<group>_<option>``, which the group files in ``conf/`` extend
    (``- /schema_env@_here_``). They are top-level configs, not group options, so that Hydra never
    offers them as ``env=...`` choices."""
    names = {"schema_config": Config}
    for group, schema in group_schemas().items():
        options = {"": schema} if isinstance(schema, type) else schema[1]
        names.update({"_".join(filter(None, ("schema", group, o))): cls for o, cls in options.items()})
    return names


def with_schema_defaults(saved: dict) -> DictConfig:
    """A run's saved config with every key that sacpipe's schema has and the config lacks, at its
    schema default.

    A checkpoint written before a key existed holds no value for it; the code that wrote it
    behaved as the key's default does (the rule for adding a key: its default keeps the old
    behaviour), so resuming or comparing such a run takes the default. Keys the config has are
    never changed, but a key sacpipe no longer has (:data:`RETIRED`) is dropped when it holds the
    value that behaves as sacpipe does now, and refused otherwise.

    Raises:
        ConfigError: for a retired key that holds another value (such a run cannot go on as it was).
    """
    saved = copy.deepcopy(saved)
    for key, (kept, why) in RETIRED.items():
        parent, _, leaf = key.rpartition(".")
        node = saved.get(parent) if parent else saved
        if isinstance(node, dict) and leaf in node:
            value = node.pop(leaf)
            if value != kept:
                raise ConfigError(key, value, f"{kept!r} only: {why}")
    base = OmegaConf.to_container(OmegaConf.structured(Config))
    for group in group_schemas():
        node = saved.get(group)
        if isinstance(node, dict):
            base[group] = OmegaConf.to_container(OmegaConf.structured(group_schema(group, node)))
        else:
            base.pop(group, None)

    def fill(target: dict, defaults: dict) -> dict:
        for key, value in defaults.items():
            if key not in target:
                target[key] = value
            elif isinstance(value, dict) and isinstance(target[key], dict):
                fill(target[key], value)
        return target

    return OmegaConf.create(fill(saved, base))


# Keys sacpipe no longer has, with the value that behaves as sacpipe does without them, and why.
RETIRED: dict[str, tuple[Any, str]] = {
    "network.critic_dtype": ("float32", "bfloat16 matmuls were removed (they cost learning, docs/BENCHMARKS.md)"),
    "network.actor_dtype": ("float32", "bfloat16 matmuls were removed (they cost learning, docs/BENCHMARKS.md)"),
}


def register_configs() -> None:
    """Store the schemas so that the YAML files in ``conf/`` are type-checked against them, and
    register the resolvers the output layout uses (``sacpipe_setting``, ``sacpipe_run_dir``)."""
    if not OmegaConf.has_resolver("sacpipe_setting"):
        OmegaConf.register_new_resolver("sacpipe_setting", setting_name)
    if not OmegaConf.has_resolver("sacpipe_run_dir"):
        # cached: Hydra resolves the run folder more than once, and a resume's folder names the time
        OmegaConf.register_new_resolver("sacpipe_run_dir", run_dir_for, use_cache=True)
    cs = ConfigStore.instance()
    for name, schema in schema_names().items():
        cs.store(name=name, node=schema)
    cs.store(name="schema_evaluate", node=EvaluateConfig)
