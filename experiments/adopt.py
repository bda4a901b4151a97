"""``python -m experiments adopt <preset> [overrides ...]``: give a preset's cells the runs
that were trained before sweeps had run keys, so that the sweep skips them.

For each cell of the preset (as ``run.py -m +experiment=<preset> [overrides]`` would run it)
it composes the config, computes the run key, and looks in the preset's MLflow experiment
for runs without a key whose logged params equal that config (the tracking, sweep and resume
fields aside; a param the run lacks counts as equal only if the config's value is null, a
setting added later whose default keeps the old behaviour, or a setting declared neutral
at its neutral value, ``lwh.identity.neutral_values``). The newest finished match (else
the newest running one) is tagged as the cell's run, exactly as a sweep would have tagged
it. Nothing else is changed; ``--dry-run`` only reports.

``--from EXPERIMENT`` (repeatable) also looks in other experiments: a cell still without a
run gets a copy (:func:`lwh.tracking.copy.copy_run`: params, metric histories, tags,
artifacts) of the newest finished run there with the cell's run key (or, untagged, equal
params), tagged as the cell's run and with ``lwh.copied_from``. Fig. 6's cells at σ_h = 0.4,
β = 5e-5 are Table I's LwH runs: ``adopt fig6 --from table1`` saves training them twice.

``--from-export FILE`` (repeatable) does the same from analysis exports, for a grid that
goes on on a new machine: a cell still without a run gets the newest FINISHED run of the
files with the cell's run key, restored into the preset's experiment
(:mod:`experiments.from_export`). ``adopt fig6 --from-export docs/results/fig6.zip`` before
``run.py -m +experiment=fig6`` trains only the cells the export has not finished.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.status import PRESET_DIR, load_preset
from lwh.identity import KEY_EXCLUDED, KEY_EXCLUDED_PREFIXES, config_diff, run_key
from lwh.sweep import expand, variant
from lwh.tracking.copy import copy_run
from lwh.tracking.previous import previous_runs
from lwh.tracking.runs import StoredRun, UnknownExperimentError, iter_runs, list_experiments
from lwh.tracking.tags import CELL_TAG, COPIED_FROM_TAG, RUN_KEY_TAG, SWEEP_ARGS_TAG, SWEEP_TAG, VARIANT_TAG
from lwh.tracking.uri import CredentialsInUriError, resolve_tracking_uri

CONF = Path(__file__).resolve().parent.parent / "conf"


def differences(flat: dict[str, Any], params: dict[str, str]) -> list[str]:
    """The config keys in which a run's logged params differ from ``flat`` (the run key's
    excluded keys aside; a param the run lacks counts as its neutral value, else null:
    ``lwh.identity.config_diff``)."""
    diff = config_diff(
        params, flat, ignore_keys=KEY_EXCLUDED, ignore_prefixes=KEY_EXCLUDED_PREFIXES, as_text=True
    )
    return [d.key for d in diff]


def compose_flat(overrides: list[str]) -> dict[str, Any]:
    """A job's flattened config, composed as run.py composes it."""
    from hydra import compose, initialize_config_dir

    from lwh.config import flatten, register_configs

    register_configs()
    os.environ.setdefault("LWH_EXPERIMENTS", str(PRESET_DIR.parent))
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return flatten(compose("config", overrides=overrides))


def _all_runs(uri: str, experiment: str) -> list[StoredRun]:
    """An experiment's active runs, newest first (none if it is not an active experiment)."""
    try:
        return list(iter_runs(uri, [experiment]))
    except UnknownExperimentError:
        return []


def _copy_from_sources(
    source_runs: list[StoredRun], key: str, flat: dict[str, Any], taken: set[str]
) -> StoredRun | None:
    """The newest finished run of the sources with run key ``key`` (else untagged with
    params equal to ``flat``) not yet taken; None if there is none."""
    finished = [r for r in source_runs if r.status == "FINISHED" and r.run_id not in taken]
    keyed = [r for r in finished if r.tags.get(RUN_KEY_TAG) == key]
    if not keyed:
        keyed = [r for r in finished if RUN_KEY_TAG not in r.tags and not differences(flat, r.params)]
    if not keyed:
        return None
    run = max(keyed, key=lambda r: r.start_time or 0)
    taken.add(run.run_id)
    return run


def _create_experiment(client: Any, uri: str, name: str) -> Any:
    """Create the preset's experiment (artifacts under ./mlruns, as run.py places them)."""
    from lwh.tracking.store import prepare_store

    print(f"creating MLflow experiment {name!r} at {uri} (artifacts under {Path.cwd() / 'mlruns'})")
    return client.get_experiment(prepare_store(uri, name, Path.cwd() / "mlruns"))


def main(argv: Sequence[str]) -> int:
    """``adopt <preset> [overrides ...] [--from EXPERIMENT ...] [--from-export FILE ...]
    [--tracking-uri URI] [--dry-run]``."""
    from hydra_plugins.lwh_grid_sweeper.grid_sweeper import hydra_parser
    from lwh.tracking.store import open_store

    parser = argparse.ArgumentParser(prog="python -m experiments adopt", description=__doc__.splitlines()[0])
    parser.add_argument("preset")
    parser.add_argument("overrides", nargs="*", help="the sweep command's overrides, if it had any")
    parser.add_argument("--tracking-uri", default=None)
    parser.add_argument("--dry-run", action="store_true", help="report what would be tagged; tag nothing")
    parser.add_argument(
        "--from",
        dest="sources",
        action="append",
        default=[],
        metavar="EXPERIMENT",
        help="also copy in finished runs of the same config from this MLflow experiment (repeatable)",
    )
    parser.add_argument(
        "--from-export",
        dest="exports",
        action="append",
        default=[],
        metavar="FILE",
        type=Path,
        help="also restore finished runs with the cell's run key from this analysis export (repeatable)",
    )
    args = parser.parse_args(list(argv))
    preset = load_preset(args.preset)
    exported = None
    if args.exports:
        from experiments.from_export import ExportRuns

        missing = [str(p) for p in args.exports if not p.is_file()]
        if missing:
            raise SystemExit(f"error: --from-export: no file {', '.join(missing)}")
        exported = ExportRuns(args.exports)  # SystemExit naming a file that is not an export
    try:
        uri = resolve_tracking_uri(args.tracking_uri, Path.cwd(), "--tracking-uri")
    except CredentialsInUriError as err:
        raise SystemExit(f"error: {err}") from None
    client = open_store(uri)  # creates an sqlite store that is not there yet
    names = list_experiments(uri)
    for source in args.sources:
        if source == preset.experiment:
            raise SystemExit(f"error: --from {source!r} is the preset's own experiment")
        if client.get_experiment_by_name(source) is None:
            raise SystemExit(f"error: --from: no MLflow experiment {source!r} at {uri}; there are {names}")
    exp = client.get_experiment_by_name(preset.experiment)
    if exp is None and not args.sources and exported is None:
        raise SystemExit(f"error: no MLflow experiment {preset.experiment!r} at {uri}; there are {names}")
    runs = _all_runs(uri, preset.experiment) if exp is not None else []
    source_runs = []
    for name in args.sources:
        source_runs += _all_runs(uri, name)
    command = [f"+experiment={args.preset}", *args.overrides]
    cells = expand(preset.subgrids, preset.params, command, hydra_parser())
    taken: set[str] = set()
    adopted = 0
    for cell in cells:
        flat = compose_flat(cell.overrides)
        key = run_key(flat)
        tagged = [r for r in runs if r.tags.get(RUN_KEY_TAG) == key]
        tags = {
            RUN_KEY_TAG: key,
            SWEEP_TAG: preset.name,
            VARIANT_TAG: variant(cell.fixed),
            CELL_TAG: cell.label,
            SWEEP_ARGS_TAG: json.dumps(command),
        }
        done = [r for r in tagged if r.status == "FINISHED"]
        if tagged and (done or exported is None or not exported.has(key, taken)):
            run = (done or tagged)[0]
            print(f"{cell.label}: already has its run ({run.run_id}, {run.status})")
            continue
        # Runs a copy or restore cut short (marked, never keyed) are no one's.
        free = [
            r
            for r in runs
            if RUN_KEY_TAG not in r.tags and COPIED_FROM_TAG not in r.tags and r.run_id not in taken
        ]
        matches = [r for r in free if not differences(flat, r.params)] if not tagged else []
        usable = [r for r in matches if r.status in ("FINISHED", "RUNNING")]
        if not tagged and not usable and source_runs:
            copied = _copy_from_sources(source_runs, key, flat, taken)
            if copied is not None:
                verb = "would copy" if args.dry_run else "copied"
                where = f"{copied.experiment}/{copied.run_id}"
                if not args.dry_run:
                    if exp is None:
                        exp = _create_experiment(client, uri, preset.experiment)
                    new_id = copy_run(client, copied.run_id, exp.experiment_id, tags)
                    where += f" as {new_id}"
                print(f"{cell.label}: {verb} {where}")
                adopted += 1
                continue
        if not usable and exported is not None:
            # A cell with only unfinished runs of its key (cut short, or training now) also
            # takes the export's finished run: a finished run settles a sweep's job.
            rid = exported.take(key, taken)
            if rid is not None:
                verb = "would restore" if args.dry_run else "restored"
                where = exported.describe(rid)
                if not args.dry_run:
                    if exp is None:
                        exp = _create_experiment(client, uri, preset.experiment)
                    if any(p.status == "FINISHED" for p in previous_runs(uri, preset.experiment, key)):
                        print(f"{cell.label}: already has its run (finished while adopt ran)")
                        continue
                    where += f" as {exported.restore(client, rid, exp.experiment_id, tags)}"
                print(f"{cell.label}: {verb} {where}")
                adopted += 1
                continue
        if not matches:
            closest = min(free, key=lambda r: len(differences(flat, r.params)), default=None)
            why = f"; the closest differs in {differences(flat, closest.params)[:6]}" if closest else ""
            if exported is not None:
                why += exported.why_not(key)
            print(f"{cell.label}: no matching run{why}")
            continue
        order = {"FINISHED": 0, "RUNNING": 1}
        matches.sort(key=lambda r: (order.get(r.status, 2), -(r.start_time or 0)))
        run = matches[0]
        if run.status not in order:
            print(f"{cell.label}: only {run.status} matches ({run.run_id}); the sweep reruns it")
            continue
        taken.add(run.run_id)
        verb = "would adopt" if args.dry_run else "adopted"
        print(f"{cell.label}: {verb} {run.run_id} ({run.status})")
        if not args.dry_run:
            for k, v in tags.items():
                client.set_tag(run.run_id, k, v)
        adopted += 1
    print(
        f"{adopted} of {len(cells)} cells {'would be' if args.dry_run else ''} given an earlier run".replace(
            "  ", " "
        )
    )
    return 0
