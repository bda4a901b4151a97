"""``hydra/sweeper=grid`` (default for ``-m``): Hydra's basic sweeper plus preset grids.

A preset's ``hydra.sweeper.grids.<preset>`` is a union of sub-grids (``lwh.sweep``), so one
command runs a whole paper artifact (Table I's four algorithms, A3C once per seed); the
command line narrows or changes it (``seed=0``, ``algo=lwh``) or adds settings and axes.
Combining two presets that carry grids, or sweeping over presets, is refused with a clear
error instead of dropping a grid silently (hydra #2807).

Each job gets three ``sweep.*`` overrides that the run records as MLflow tags and that leave
its run key alone: ``sweep.name`` (the preset), ``sweep.variant`` (the command line's other
settings) and ``sweep.cell`` (its place on the grid). ``python -m experiments status`` reads
them back. Whether a re-run skips or resumes a job is decided by the training loop from the
run key, so it works with every launcher.
"""

import json
import logging
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn
from hydra.plugins.launcher import Launcher
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

from lwh.sweep import Axis, Cell, GridError, expand, preset_grid, variant

log = logging.getLogger(__name__)


@dataclass
class GridSweeperConf:
    """``hydra.sweeper.*``."""

    _target_: str = "hydra_plugins.lwh_grid_sweeper.grid_sweeper.GridSweeper"
    #: Jobs handed to the launcher at once (null: all).
    max_batch_size: int | None = None
    #: Axes for every sub-grid, as Hydra's basic sweeper takes them (``seed: 0,1,2``).
    params: dict[str, str] | None = None
    #: ``<preset>: [sub-grid, ...]``, each sub-grid ``key: values``; set by a preset.
    grids: dict[str, Any] = field(default_factory=dict)


def _open(conf: type) -> DictConfig:
    """A dataclass's defaults as a plain config node (keys not in the dataclass may be added)."""
    node = OmegaConf.create(OmegaConf.to_container(OmegaConf.structured(conf)))
    assert isinstance(node, DictConfig)
    return node


# Stored as a plain (open) node, so that a preset can hand the sweep to another lwh sweeper
# by its ``_target_`` with that sweeper's own keys: Hydra does not apply an
# ``override /hydra/sweeper`` from a config appended on the command line (``+experiment=``).
# A key that neither sweeper takes is refused when the sweeper is made (TypeError naming it).
ConfigStore.instance().store(group="hydra/sweeper", name="grid", node=_open(GridSweeperConf), provider="lwh")


def hydra_parser(config_loader: Any = None) -> Any:
    """A :data:`lwh.sweep.Parser` on Hydra's override grammar (discrete sweeps only)."""
    parser = OverridesParser.create(config_loader=config_loader)

    def parse(items: list[str]) -> list[Axis]:
        axes = []
        for override in parser.parse_overrides(list(items)):
            key = override.get_key_element()
            if override.is_sweep_override():
                if not override.is_discrete_sweep():
                    raise GridError(f"{key}: only lists of values (a,b,c) and range() sweep on a grid")
                strings = tuple(override.sweep_string_iterator())
                values = tuple(override.sweep_iterator())
            else:
                strings = (override.get_value_element_as_str(),)
                values = (override.value(),)
            axes.append(Axis(key, strings, values))
        return axes

    return parse


def sweep_cells(
    config: DictConfig, arguments: list[str], config_loader: Any = None
) -> tuple[str | None, list[Cell]]:
    """The preset's name and the cells of the sweep ``arguments`` make of ``config``."""
    sweeper = config.hydra.sweeper
    grids = _plain(sweeper.get("grids"))
    params = _plain(sweeper.get("params"))
    assert isinstance(grids, dict) and isinstance(params, dict)
    name, subgrids = preset_grid(grids)
    params = {str(k): str(v) for k, v in params.items()}
    return name, expand(subgrids, params, arguments, hydra_parser(config_loader))


def _plain(node: Any) -> Any:
    """A config node as plain containers ({} for none)."""
    if node is None:
        return {}
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def job_overrides(name: str | None, cells: list[Cell], arguments: list[str]) -> list[list[str]]:
    """Each cell's overrides plus its ``sweep.*`` record."""
    args = json.dumps([a for a in arguments if not a.startswith(("hydra.", "hydra/", "sweep."))])
    jobs = []
    for cell in cells:
        record = [
            f"sweep.args={quoted(args)}",
            f"sweep.name={quoted(name or '')}",
            f"sweep.variant={quoted(variant(cell.fixed))}",
            f"sweep.cell={quoted(cell.label)}",
        ]
        jobs.append([*cell.overrides, *record])
    return jobs


def prepare_store_before_jobs(config: DictConfig) -> None:
    """Create the MLflow store and experiment before any job starts, whatever the launcher
    (``jobenv.prepare_tracking_stores``); a URI with credentials is refused first."""
    from hydra_plugins.lwh_population_launcher.jobenv import prepare_tracking_stores
    from lwh.tracking.uri import CredentialsInUriError, refuse_credentials

    try:
        refuse_credentials(
            OmegaConf.select(config, "tracking.tracking_uri", default=None), "tracking.tracking_uri"
        )
        prepare_tracking_stores([config], Path.cwd())  # $MLFLOW_TRACKING_URI is checked there
    except CredentialsInUriError as err:  # the message names the setting, not the URI
        refuse(str(err))


def refuse(message: str) -> NoReturn:
    """A bad sweep: the message alone (as run.py reports a bad config), exit status 2, before
    any job starts."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def quoted(text: str) -> str:
    """``text`` as a quoted override value (Hydra's grammar)."""
    # The grammar reads a backslash as an escape only before a quote (or the closing quote).
    text = re.sub(r"(\\+)(?='|$)", lambda m: m.group(1) * 2, text)
    return "'" + text.replace("'", "\\'") + "'"


class GridSweeper(Sweeper):
    """Expands the sweep (``lwh.sweep.expand``) and hands its jobs to the launcher."""

    def __init__(
        self, max_batch_size: int | None = None, params: dict[str, str] | None = None, grids: Any = None
    ) -> None:
        super().__init__()
        self.max_batch_size = max_batch_size
        self.config: DictConfig | None = None
        self.launcher: Launcher | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        """Instantiate the launcher."""
        from hydra.core.plugins import Plugins

        self.hydra_context = hydra_context
        self.config = config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    def sweep(self, arguments: list[str]) -> Any:
        """Run every cell: ``max_batch_size`` jobs per launch."""
        assert self.config is not None and self.launcher is not None and self.hydra_context is not None
        try:
            name, cells = sweep_cells(self.config, arguments, self.hydra_context.config_loader)
        except GridError as err:
            refuse(str(err))
        jobs = job_overrides(name, cells, arguments)
        log.info("Sweep %s: %d job(s)", name or "(no preset)", len(jobs))
        prepare_store_before_jobs(self.config)
        sweep_dir = Path(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        size = self.max_batch_size or len(jobs)
        returns: list[list[JobReturn]] = []
        for start in range(0, len(jobs), size):
            batch = jobs[start : start + size]
            tic = time.perf_counter()
            self.validate_batch_is_legal(batch)
            log.debug("validated %d jobs in %.2f s", len(batch), time.perf_counter() - tic)
            returns.append(list(self.launcher.launch(batch, initial_job_idx=start)))
        # Every batch ran; a failed job fails the sweep now (its error is raised).
        for results in returns:
            for r in results:
                _ = r.return_value
        return returns
