"""Hydra plugin: the sweeper of ``python -m sacpipe.main --multirun`` (conf/hydra/sweeper/sacpipe.yaml).

Hydra's basic sweeper, which first composes and validates every job (:func:`sacpipe.sweep_plan.plan_sweep`),
so that a value refused among the swept values stops the sweep before any job trains or any folder
is made; with ``dry_run`` (``--dry-run``) it lists the jobs and their folders and runs none.
"""

from __future__ import annotations

from typing import Any

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser


class SacpipeSweeper(BasicSweeper):
    def __init__(self, max_batch_size: int | None = None, params: dict[str, str] | None = None, dry_run: bool = False):
        super().__init__(max_batch_size=max_batch_size, params=params)
        self.dry_run = dry_run

    def sweep(self, arguments: list[str]) -> Any:
        from sacpipe.sweep_plan import dry_run_lines, given_folder, plan_sweep

        assert self.config is not None and self.hydra_context is not None
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        overrides = parser.parse_overrides([*self._parse_config(), *arguments])
        jobs = [job for batch in self.split_arguments(overrides, None) for job in batch]
        swept = {o.input_line.partition("=")[0] for o in overrides if o.is_sweep_override()}
        planned = plan_sweep(self.hydra_context.config_loader, self.config, jobs, swept)
        if self.dry_run:
            sweep_dir = str(self.config.hydra.sweep.dir)
            print(
                "\n".join(dry_run_lines(planned, sweep_dir, given_folder(self.config.hydra, "hydra.sweep.dir"))),
                flush=True,
            )
            return []
        return super().sweep(arguments)
