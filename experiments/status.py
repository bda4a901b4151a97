"""``python -m experiments status <preset> [overrides ...]``: where a preset's sweeps stand.

It reads MLflow only (the runs' ``lwh.*`` tags and latest metrics, through
:func:`lwh.tracking.runs.iter_runs`: an sqlite store is read directly, which keeps a 96-run
report well under a second) and composes no config: the
cells come from the preset's grid (``lwh.sweep.expand``) and from the sweep commands the
runs recorded. Each sweep setting (the command line's overrides besides the grid, the
``lwh.variant`` tag) is one table, with a row per cell: done (final and best success),
running (steps and rate), stalled (RUNNING in MLflow, but no process holds its run
directory, or, where that directory is not on this machine, no heartbeat for ``STALE_S``:
killed, its machine gone; ``lwh.identity.is_alive``), failed, killed, or missing; then an
ETA for the rest.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from experiments.study_status import is_study_preset
from lwh.identity import is_alive
from lwh.schema import TrainSchema
from lwh.sweep import Cell, expand, preset_grid, variant
from lwh.tracking.previous import run_that_counts
from lwh.tracking.runs import UnknownExperimentError, iter_runs
from lwh.tracking.tags import (
    CELL_TAG,
    PROGRESS_TAG,
    RUN_DIR_TAG,
    SWEEP_ARGS_TAG,
    SWEEP_TAG,
    VARIANT_TAG,
    Progress,
)
from lwh.tracking.uri import CredentialsInUriError, resolve_tracking_uri

#: Where the presets live (run.py's ``LWH_EXPERIMENTS``).
PRESET_DIR = Path(os.environ.get("LWH_EXPERIMENTS", Path(__file__).resolve().parent)) / "experiment"

_TAGS = (VARIANT_TAG, CELL_TAG, PROGRESS_TAG, SWEEP_ARGS_TAG, RUN_DIR_TAG)
_METRICS = ("eval/success_rate", "eval/best_success_rate")


@dataclass
class RunRecord:
    """One MLflow run of a sweep, as status needs it."""

    run_id: str
    status: str
    start_time_ms: int
    tags: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)

    @property
    def progress(self) -> dict[str, Any]:
        """Its last heartbeat (:class:`~lwh.tracking.tags.Progress`): steps, total, fps, time,
        start_steps, those the tag has ({} if none or unreadable)."""
        beat = Progress.parse(self.tags.get(PROGRESS_TAG))
        return {} if beat is None else beat.as_dict()

    def state(self, now: float) -> str:
        """done, running, stalled, failed or killed."""
        if self.status == "FINISHED":
            return "done"
        if self.status in ("FAILED", "KILLED"):
            return self.status.lower()
        # A run directory on this machine tells at once (its lock); elsewhere the heartbeat.
        run_dir = self.tags.get("run_dir")
        beat = self.progress.get("time")
        last = float(beat) if beat is not None else self.start_time_ms / 1000
        alive = is_alive(Path(run_dir) if run_dir else None, self.status, last, now)
        return "running" if alive else "stalled"


@dataclass(frozen=True)
class Preset:
    """A preset's grid, MLflow experiment and budget, read from its yaml file."""

    name: str
    experiment: str
    subgrids: list[dict[str, str]]
    params: dict[str, str]
    total_steps: int


def load_preset(name: str) -> Preset:
    """Read ``experiments/experiment/<name>.yaml`` (no config composition).

    Raises:
        SystemExit: an unknown preset (the known ones are listed).
    """
    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))
        raise SystemExit(f"error: no preset {name!r}; the presets are {', '.join(known)}")
    node = OmegaConf.to_container(OmegaConf.load(path))
    assert isinstance(node, dict)
    sweeper = node.get("hydra", {}).get("sweeper", {})
    grid_name, subgrids = preset_grid(sweeper.get("grids"))
    params = (
        {} if is_study_preset(sweeper) else {str(k): str(v) for k, v in (sweeper.get("params") or {}).items()}
    )
    total = node.get("train", {}).get("total_steps", TrainSchema.total_steps)
    experiment = node.get("tracking", {}).get("experiment", name)
    return Preset(grid_name or name, experiment, subgrids, params, int(total))


def _study_preset(name: str) -> bool:
    """Whether preset ``name`` runs an Optuna study (its grid is a search space)."""
    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        return False
    from experiments.study_status import is_study_preset

    node = OmegaConf.to_container(OmegaConf.load(path))
    assert isinstance(node, dict)
    return is_study_preset(node.get("hydra", {}).get("sweeper", {}))


def read_runs(uri: str, experiment: str, sweep: str, via: str = "auto") -> list[RunRecord] | None:
    """The active runs tagged ``lwh.sweep=<sweep>`` in ``experiment``, newest first (None: no
    such experiment, or no store yet); ``via``: as :func:`lwh.tracking.runs.iter_runs`."""
    try:
        return [
            RunRecord(
                r.run_id,
                r.status,
                int(r.start_time or 0),
                {k: v for k, v in r.tags.items() if k in _TAGS},
                {k: v for k, v in r.metrics.items() if k in _METRICS},
            )
            for r in iter_runs(uri, [experiment], tags={SWEEP_TAG: sweep}, params=False, via=via)
        ]
    except (UnknownExperimentError, FileNotFoundError):
        return None


@dataclass
class Row:
    """A cell of a sweep and its newest run (None: missing)."""

    cell: str
    run: RunRecord | None
    state: str


@dataclass
class Section:
    """One sweep setting of a preset: its cells and their states."""

    variant: str
    total_steps: int
    rows: list[Row]


def _args(text: str) -> list[str]:
    """A run's recorded sweep command ([] if the tag is unreadable: the preset's own grid)."""
    try:
        args = json.loads(text)
    except ValueError:
        return []
    return [str(a) for a in args] if isinstance(args, list) else []


def _cells_of(preset: Preset, args: Sequence[str]) -> list[Cell]:
    from hydra_plugins.lwh_grid_sweeper.grid_sweeper import hydra_parser

    return expand(preset.subgrids, preset.params, list(args), hydra_parser())


def sections(preset: Preset, runs: list[RunRecord], overrides: Sequence[str], now: float) -> list[Section]:
    """The preset's sweep settings with their cells: those of ``overrides`` alone if given,
    else each setting found in ``runs`` (the preset as it is when there are none). The
    preset as it is lists its whole grid where its recorded sweeps only narrowed it; else,
    and for another setting, the cells the recorded sweep commands asked for."""
    by_variant: dict[str, list[RunRecord]] = {}
    for r in runs:
        by_variant.setdefault(r.tags.get(VARIANT_TAG, ""), []).append(r)
    commands: dict[str, list[list[str]]] = {}
    if overrides:
        cells = _cells_of(preset, overrides)
        wanted = variant(cells[0].fixed)
        commands[wanted] = [list(overrides)]
    else:
        for v, rs in sorted(by_variant.items()):
            seen = {r.tags.get(SWEEP_ARGS_TAG, "[]") for r in rs}
            commands[v] = [_args(a) for a in sorted(seen)]
        # The preset as it is shows its whole grid, the cells no sweep has started yet
        # included, when its sweeps only narrowed it (prior=senavo): they are parts of the
        # one grid. A sweep that extends it (seed=3) keeps to the cells asked for.
        if "" in commands and [] not in commands[""]:
            grid = {c.label for c in _cells_of(preset, [])}
            if all(c.label in grid for args in commands[""] for c in _cells_of(preset, args)):
                commands[""].insert(0, [])
        if not commands:
            commands[""] = [[]]
    out = []
    for v, args_list in commands.items():
        labels: list[str] = []
        total = preset.total_steps
        for args in args_list:
            for cell in _cells_of(preset, args):
                if cell.label not in labels:
                    labels.append(cell.label)
            for item in args:
                if item.split("=", 1)[0] == "train.total_steps":
                    total = int(float(item.split("=", 1)[1]))
        # A cell's run: the one that counts, as a sweep decides (run_that_counts).
        of_cell: dict[str, list[RunRecord]] = {}
        for r in by_variant.get(v, []):
            of_cell.setdefault(r.tags.get(CELL_TAG, ""), []).append(r)
        newest = {label: run_that_counts(rs) for label, rs in of_cell.items()}
        rows = []
        for label in labels:
            run = newest.get(label)
            rows.append(Row(label, run, run.state(now) if run else "missing"))
        out.append(Section(v, total, rows))
    return out


def eta_line(section: Section) -> str:
    """How much is left and, from the measured rates, when it should be done.

    With runs training, their summed heartbeat rates. Otherwise the finished runs' combined
    throughput: the env steps of each run's last process over the time those processes
    trained (``trained_span``), overlapping spans counted once, so runs that trained as
    populations, side by side, count as the machine ran them (a run's per-run rate in a
    population of 12 is an eighth of a lone run's). Where no finished run has a span, the
    median per-run rate, one run at a time.
    """
    left = 0
    running_fps = 0.0
    done_fps = []
    spans: list[tuple[float, float]] = []
    done_steps = 0
    for row in section.rows:
        prog = row.run.progress if row.run else {}
        total = int(prog.get("total", section.total_steps))
        if row.state == "done":
            assert row.run is not None
            if prog.get("fps"):
                done_fps.append(float(prog["fps"]))
            trained = trained_span(row.run)
            if trained is not None:
                spans.append(trained[:2])
                done_steps += trained[2]
            continue
        left += max(total - int(prog.get("steps", 0)), 0) if row.state in ("running", "stalled") else total
        if row.state == "running" and prog.get("fps"):
            running_fps += float(prog["fps"])
    running = sum(1 for row in section.rows if row.state == "running")
    if left == 0:
        return "nothing left"
    if running_fps > 0:
        rate, how = running_fps, f"the {running} running runs' measured {running_fps:,.0f} env-steps/s"
    elif spans:
        trained = union_length(spans)
        rate = done_steps / trained
        how = (
            f"the {len(spans)} finished runs' combined {rate:,.0f} env-steps/s ({done_steps:,} steps "
            f"in the {_duration(trained)} they trained, overlaps counted once), if the rest train as they did"
        )
    elif done_fps:
        per_run = sorted(done_fps)[len(done_fps) // 2]
        rate = per_run
        how = f"{per_run:,.0f} env-steps/s per run (the finished runs' median), one run at a time"
    else:
        return f"{left:,} env steps left; no measured rate yet"
    return f"{left:,} env steps left; ETA {_duration(left / rate)} at {how}"


def trained_span(run: RunRecord) -> tuple[float, float, int] | None:
    """When a finished run's last process trained it, and the env steps it did: from its
    last heartbeat, ``(time - (steps - start_steps) / fps, time, steps - start_steps)``.
    A heartbeat from before ``start_steps`` was recorded: from the run's start time to its
    last heartbeat, all its steps (a run resumed then counts its downtime). None where the
    heartbeat or the start time is missing."""
    prog = run.progress
    end, steps, fps = prog.get("time"), int(prog.get("steps") or 0), float(prog.get("fps") or 0)
    if end is None or steps <= 0:
        return None
    end = float(end)
    if "start_steps" in prog:
        done = steps - int(prog["start_steps"])
        return (end - done / fps, end, done) if done > 0 and fps > 0 else None
    start = run.start_time_ms / 1000
    return (start, end, steps) if run.start_time_ms > 0 and end > start else None


def union_length(spans: list[tuple[float, float]]) -> float:
    """The length of the union of the intervals ``(start, end)``: overlaps count once."""
    total, reach = 0.0, float("-inf")
    for start, end in sorted(spans):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def render(preset: Preset, uri: str, found: list[RunRecord] | None, secs: list[Section]) -> str:
    """The report, as text."""
    lines = [f"{preset.name}: MLflow experiment {preset.experiment!r} at {uri}"]
    if found is None:
        lines.append("  (the experiment does not exist yet: nothing has run)")
    for sec in secs:
        counts = {
            s: sum(1 for r in sec.rows if r.state == s)
            for s in ("done", "running", "stalled", "failed", "killed", "missing")
        }
        lines.append("")
        lines.append(
            f"settings: {sec.variant or '(the preset as it is)'}; {sec.total_steps:,} env steps per run"
        )
        width = max([len(r.cell) for r in sec.rows] + [4])
        lines.append(f"  {'cell':<{width}}  {'state':<8} {'success':>7} {'best':>5}  progress")
        for row in sec.rows:
            success = best = ""
            progress = ""
            if row.run is not None:
                m = row.run.metrics
                if "eval/success_rate" in m:
                    success = f"{m['eval/success_rate']:.2f}"
                if "eval/best_success_rate" in m:
                    best = f"{m['eval/best_success_rate']:.2f}"
                prog = row.run.progress
                if prog:
                    progress = f"{int(prog.get('steps', 0)):,}/{int(prog.get('total', sec.total_steps)):,}"
                    if row.state == "running" and prog.get("fps"):
                        progress += f" at {float(prog['fps']):,.0f}/s"
                    if row.state == "stalled":
                        progress += (
                            f", no heartbeat for {_duration(time.time() - float(prog.get('time', 0)))}"
                        )
            lines.append(f"  {row.cell:<{width}}  {row.state:<8} {success:>7} {best:>5}  {progress}")
        summary = ", ".join(f"{n} {s}" for s, n in counts.items() if n or s in ("done", "missing"))
        lines.append(f"  {len(sec.rows)} cells: {summary}; {eta_line(sec)}")
    return "\n".join(lines)


def main(argv: Sequence[str]) -> int:
    """``status <preset> [overrides ...] [--tracking-uri URI]``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m experiments status", description=__doc__.splitlines()[0])
    parser.add_argument(
        "preset", help="a preset in experiments/experiment/ (table1, fig6, fig7, fig8, smoke)"
    )
    parser.add_argument(
        "overrides", nargs="*", help="the sweep command's overrides (seed=0 ...): that sweep only"
    )
    parser.add_argument(
        "--tracking-uri", default=None, help="MLflow store (default: $MLFLOW_TRACKING_URI, ./mlflow.db)"
    )
    args = parser.parse_args(list(argv))
    study = _study_preset(args.preset)
    preset = load_preset(args.preset)
    overrides = [o for o in args.overrides if not o.startswith("tracking.tracking_uri=")]
    configured = next(
        (o.split("=", 1)[1] for o in args.overrides if o.startswith("tracking.tracking_uri=")), None
    )
    source = "--tracking-uri" if args.tracking_uri else "tracking.tracking_uri"
    try:
        uri = resolve_tracking_uri(args.tracking_uri or configured, Path.cwd(), source)
    except CredentialsInUriError as err:
        raise SystemExit(f"error: {err}") from None
    experiment = next(
        (o.split("=", 1)[1] for o in overrides if o.startswith("tracking.experiment=")), preset.experiment
    )
    if study:
        from experiments.study_status import render_studies

        print(render_studies(uri, experiment, args.preset))
        return 0
    preset = Preset(preset.name, experiment, preset.subgrids, preset.params, preset.total_steps)
    found = read_runs(uri, preset.experiment, preset.name)
    print(render(preset, uri, found, sections(preset, found or [], overrides, time.time())))
    return 0
