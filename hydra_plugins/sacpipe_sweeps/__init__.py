"""Hydra plugin: the repository's ``sweeps/`` folder (versioned sweep configs) as the config group
``sweeps``, so that ``python -m sacpipe.main +sweeps=alpha_mode`` finds ``sweeps/alpha_mode.yaml``.

A search-path entry is a root whose every folder is a config group. The folder ``sweeps/`` is at
the repository's root, beside ``outputs/``, ``.venv/`` and the rest, so the root itself cannot be
the entry: ``--help`` would list (and walk) every folder in it. :class:`SweepsConfigSource` is
Hydra's file source narrowed to ``sweeps/``: it shows no other folder, and under ``sweeps/`` it
lists the sweep files but not ``sweeps/base/`` (what sweep files share, loaded by their defaults
lists, not a sweep of its own).
"""

from __future__ import annotations

from pathlib import Path

from hydra._internal.core_plugins.file_config_source import FileConfigSource
from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.object_type import ObjectType
from hydra.plugins.config_source import ConfigLoadError, ConfigResult
from hydra.plugins.search_path_plugin import SearchPathPlugin

REPO = Path(__file__).resolve().parents[2]
GROUP = "sweeps"


def _in_group(config_path: str) -> bool:
    return config_path == GROUP or config_path.startswith(GROUP + "/")


class SweepsConfigSource(FileConfigSource):
    """The files of ``<root>/sweeps/`` and nothing else of ``<root>``."""

    @staticmethod
    def scheme() -> str:
        return "sacpipe-sweeps"

    def load_config(self, config_path: str) -> ConfigResult:
        if not _in_group(config_path):
            raise ConfigLoadError(f"Config not found : {config_path}")
        return super().load_config(config_path)

    def is_group(self, config_path: str) -> bool:
        return (config_path == "" or _in_group(config_path)) and super().is_group(config_path)

    def is_config(self, config_path: str) -> bool:
        return _in_group(config_path) and super().is_config(config_path)

    def list(self, config_path: str, results_filter: ObjectType | None) -> list[str]:
        if config_path == "":
            return [GROUP] if results_filter in (None, ObjectType.GROUP) and self.is_group(GROUP) else []
        if config_path == GROUP:  # the sweeps, not sweeps/base/
            return super().list(config_path, ObjectType.CONFIG) if results_filter != ObjectType.GROUP else []
        return super().list(config_path, results_filter) if _in_group(config_path) else []


class SacpipeSweepsSearchPath(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        if (REPO / GROUP).is_dir() and (REPO / "conf" / "config.yaml").is_file():
            search_path.append(provider="sacpipe-sweeps", path=f"{SweepsConfigSource.scheme()}://{REPO}")
