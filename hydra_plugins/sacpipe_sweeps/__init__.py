"""Hydra plugin: adds the repository's ``sweeps/`` folder (versioned sweep configs) to the config
search path, so that ``python -m sacpipe.main +sweeps=alpha_mode`` finds ``sweeps/alpha_mode.yaml``."""

from __future__ import annotations

from pathlib import Path

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

REPO = Path(__file__).resolve().parents[2]


class SacpipeSweepsSearchPath(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        if (REPO / "sweeps").is_dir() and (REPO / "conf" / "config.yaml").is_file():
            search_path.append(provider="sacpipe-sweeps", path=f"file://{REPO}")
