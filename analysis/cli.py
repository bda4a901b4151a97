"""``python -m analysis <artifact> [--experiment NAME ...] [--tracking-uri URI] [--from FILE ...]``

Artifacts: table1, table2, fig4 ... fig9, all (every one into one folder with an index.html),
export (the runs to one file, --out FILE), experiments (list the store's) and tuning (each
Optuna study's history, importances and best settings: default, the tune_* experiments). Exit codes:
0 done; 1 the data cannot make the artifact (no runs of that kind, trajectories not
exported); 2 a usage error, an experiment or a store that does not exist.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from analysis.artifacts import ARTIFACTS, DEFAULT_EXPERIMENT, Options, Output, final_evaluations, make
from analysis.export import export, read_exports
from analysis.load import AnalysisError, Dataset, UnknownExperimentError, list_experiments, load
from lwh.tracking.uri import resolve_tracking_uri

EXAMPLES = """
examples:
  python -m analysis table1 --tracking-uri sqlite:///mlflow.db --out results
  python -m analysis fig6 --experiment fig6 --finished-only
  python -m analysis export --experiment table1 --out docs/results/table1.zip
  python -m analysis all --from docs/results/table1.zip --out results/report
  python -m analysis experiments
"""


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m analysis",
        description=__doc__.split("\n\n", 1)[1],
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("artifact", nargs="?", choices=[*ARTIFACTS, "all", "export", "experiments", "tuning"])
    p.add_argument(
        "--experiment",
        nargs="+",
        metavar="NAME",
        help="MLflow experiment(s) to read (default: the artifact's own, "
        + ", ".join(f"{k}: {v}" for k, v in DEFAULT_EXPERIMENT.items())
        + "; export: required)",
    )
    p.add_argument(
        "--tracking-uri", metavar="URI", help="MLflow store (default: $MLFLOW_TRACKING_URI, else ./mlflow.db)"
    )
    p.add_argument(
        "--from",
        dest="source",
        type=Path,
        nargs="+",
        metavar="FILE",
        help="read one or more exports instead of the store",
    )
    p.add_argument(
        "--out", type=Path, metavar="PATH", help="output folder (default: results); export: the file to write"
    )
    p.add_argument("--finished-only", action="store_true", help="leave runs still training out (listed)")
    p.add_argument("--format", nargs="+", default=["png", "pdf"], choices=["png", "pdf", "svg"])
    p.add_argument(
        "--algo", default="lwh", help="the algorithm of table2, fig5, fig6 and fig7 (default: lwh)"
    )
    p.add_argument(
        "--final-evaluations",
        nargs="+",
        type=Path,
        default=[],
        metavar="CSV",
        help="table1: CSVs with run_id, final_success (each run's final policy on more tasks)",
    )
    p.add_argument(
        "--metrics",
        nargs="+",
        default=["eval/"],
        metavar="PREFIX",
        help="export: metric-name prefixes to include (default: eval/; 'all' for every metric)",
    )
    p.add_argument(
        "--trajectories",
        type=int,
        default=4,
        metavar="N",
        help="export: evaluation episodes per run (0: none)",
    )
    p.add_argument(
        "--storage", metavar="URL", help="tuning: the studies' RDB (default: where each study's run says)"
    )
    p.add_argument("--via", choices=["auto", "sqlite", "client"], default="auto", help=argparse.SUPPRESS)
    return p


def _uri(args: argparse.Namespace) -> str:
    """``--tracking-uri``, else ``$MLFLOW_TRACKING_URI``, else ./mlflow.db (run.py's default
    store), credentials refused: :func:`lwh.tracking.uri.resolve_tracking_uri`."""
    return resolve_tracking_uri(args.tracking_uri, Path.cwd(), "--tracking-uri")


def _where(args: argparse.Namespace) -> str:
    """The data's source, as messages name it."""
    if args.source:
        return ", ".join(str(p) for p in args.source)
    return str(_uri(args))


def _fail(code: int, message: str) -> int:
    print(f"python -m analysis: {message}", file=sys.stderr)
    return code


def _read(args: argparse.Namespace, experiments: Sequence[str], metrics: Sequence[str] | None) -> Dataset:
    if args.source is not None:
        return read_exports(args.source, experiments or None)
    return load(_uri(args), experiments, metrics, via=args.via)


def _available(args: argparse.Namespace) -> list[str]:
    if args.source is not None:
        return read_exports(args.source).experiments
    return list_experiments(_uri(args))


def main(argv: Sequence[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if args.artifact is None:
        # `--from FILE ... table1`: the files' list took the artifact along.
        names = [*ARTIFACTS, "all", "export", "experiments"]
        if args.source and args.source[-1].name in names and not args.source[-1].exists():
            args.artifact, args.source = args.source[-1].name, args.source[:-1] or None
        if args.artifact is None:
            p.error("the following arguments are required: artifact")
    t0 = time.perf_counter()
    try:
        if args.artifact == "experiments":
            print("\n".join(_available(args)))
            return 0
        if args.artifact == "export":
            return _export(args)
        if args.artifact == "tuning":
            return _tuning(args)
        return _artifacts(args, t0)
    except UnknownExperimentError as err:
        return _fail(2, str(err))
    except FileNotFoundError as err:
        return _fail(2, str(err))
    except AnalysisError as err:
        return _fail(1, str(err))


def _tuning(args: argparse.Namespace) -> int:
    from analysis.tuning import studies_in_export, tuning

    experiments = args.experiment or [e for e in _available(args) if e.startswith("tune_")]
    out = args.out or Path("results/tuning")
    if args.source is not None:  # the parent runs from an export; the studies from their storage
        found = studies_in_export(read_exports(args.source, experiments or None), args.storage)
        files = tuning(None, experiments, out, args.format, args.storage, found)
    else:
        files = tuning(_uri(args), experiments, out, args.format, args.storage)
    print("\n".join(str(f) for f in files))
    return 0


def _export(args: argparse.Namespace) -> int:
    if not args.experiment or args.out is None:
        return _fail(2, "export needs --experiment NAME ... and --out FILE")
    metrics = None if args.metrics == ["all"] else args.metrics
    ds = _read(args, args.experiment, metrics)
    if metrics is not None:
        ds.metrics = ds.metrics[ds.metrics["metric"].str.startswith(tuple(metrics))].reset_index(drop=True)
    rows = export(ds, args.out, args.trajectories)
    size = args.out.stat().st_size
    print(f"{args.out}: {', '.join(f'{n} {k}' for k, n in rows.items())} rows; {size / 1024:.0f} KiB")
    return 0


def _artifacts(args: argparse.Namespace, t0: float) -> int:
    names = list(ARTIFACTS) if args.artifact == "all" else [args.artifact]
    out = args.out or Path("results")
    options = Options(
        formats=args.format,
        finished_only=args.finished_only,
        algo=args.algo,
        final_evaluations=final_evaluations(args.final_evaluations),
    )
    missing: dict[str, str] = {}
    if args.experiment:
        wanted = {n: list(args.experiment) for n in names}
    else:
        available = set(_available(args))
        wanted = {}
        for n in names:
            exp = DEFAULT_EXPERIMENT[n]
            if exp in available:
                wanted[n] = [exp]
            elif n == "fig9":
                wanted[n] = []  # the default environment needs no runs
            elif args.artifact == "all":
                missing[n] = f"no experiment {exp!r} (there: {', '.join(sorted(available))})"
            else:
                raise UnknownExperimentError([exp], sorted(available), _where(args))
    experiments = sorted({e for v in wanted.values() for e in v})
    ds = _read(args, experiments, ["eval/"]) if experiments else None
    made: list[Output] = []
    parts: dict[
        tuple[str, ...], Dataset
    ] = {}  # one dataset per set of experiments: its cells are grouped once
    for n in names:
        if n not in wanted:
            continue
        key = tuple(wanted[n])
        part = parts[key] = parts[key] if key in parts else _part(ds, wanted[n], args)
        try:
            result = make(n, part, out, options)
        except AnalysisError as err:
            if args.artifact != "all":
                raise
            missing[n] = str(err)
            continue
        made.append(result)
        print("\n".join(str(f) for f in result.files if f.name != "provenance.json"))
        if result.text and args.artifact != "all":
            print(result.text)
    if args.artifact == "all":
        from analysis.report import write_index

        source = _where(args)
        print(write_index(out, made, missing, source))
        for n, why in missing.items():
            print(f"not made: {n}: {why}", file=sys.stderr)
        if not made:
            return 1
    print(f"done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


def _part(ds: Dataset | None, experiments: Sequence[str], args: argparse.Namespace) -> Dataset:
    if ds is None or not experiments:
        from analysis.load import empty_dataset

        return empty_dataset({"tracking_uri": str(_uri(args))})
    return ds.subset(ds.runs.loc[ds.runs["experiment"].isin(experiments), "run_id"])
