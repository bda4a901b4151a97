"""PBT against the fixed schedule, at equal env steps, from MLflow: the runs of a preset's
two variants (``+experiment=pbt_lwh`` and the same with ``pbt=none``), each member's final
and best ``eval/success_rate``, and per variant the mean, the spread (standard deviation)
over the members and the mean per seed.

    python benchmarks/pbt_vs_fixed.py --tracking-uri sqlite:///mlflow.db --experiment pbt_lwh

The variants are told apart by ``pbt.interval`` (0: the fixed schedule) and ``pbt.perturb``
(the settings PBT perturbs). Only FINISHED runs count; the others are listed.
"""

from __future__ import annotations

import argparse
import statistics
from collections import defaultdict

from lwh.tracking.runs import iter_runs


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tracking-uri", default="sqlite:///mlflow.db")
    p.add_argument("--experiment", default="pbt_lwh")
    args = p.parse_args()
    arms: dict[str, list] = defaultdict(list)
    for r in iter_runs(args.tracking_uri, [args.experiment]):
        perturb = r.params.get("pbt.perturb", "sigma_h,beta")
        interval = int(r.params.get("pbt.interval", "0"))
        arm = "fixed" if interval == 0 else f"pbt (interval {interval}, perturb {perturb})"
        if r.status != "FINISHED":
            print(f"not finished: {r.name} {r.status} ({arm})")
            continue
        arms[arm].append(r)
    for arm, runs in sorted(arms.items()):
        final = [r.metrics["eval/success_rate"] for r in runs]
        best = [r.metrics.get("eval/best_success_rate", float("nan")) for r in runs]
        steps = {int(r.params["train.total_steps"]) for r in runs}
        print(f"{arm}: {len(runs)} runs, {max(steps):,} env steps each, "
              f"{len(runs) * max(steps):,} in all")  # fmt: skip
        print(f"  final success: mean {statistics.mean(final):.3f}, sd {statistics.pstdev(final):.3f}, "
              f"max {max(final):.2f}; best during training: mean {statistics.mean(best):.3f}")  # fmt: skip
        by_seed = defaultdict(list)
        for r, f in zip(runs, final, strict=True):
            by_seed[r.params["seed"]].append(f)
        print(
            "  per seed (mean final):",
            ", ".join(f"seed {s}: {statistics.mean(v):.3f}" for s, v in sorted(by_seed.items())),
        )
        for r, f, b in sorted(
            zip(runs, final, best, strict=True),
            key=lambda x: (x[0].params["seed"], float(x[0].params["sigma_h"])),
        ):
            lineage = r.tags.get("pbt.lineage")
            copies = lineage.count('"step"') if lineage else 0
            print(
                f"    seed {r.params['seed']} sigma_h {r.params['sigma_h']}: final {f:.2f}, "
                f"best {b:.2f}, copies {copies}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
