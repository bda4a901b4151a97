"""Every keyed run in the published exports (docs/results/*.zip) keeps its run key: the
config its recorded overrides compose to today hashes to the ``lwh.run_key`` it was tagged
with. A change to the schema, the yaml defaults or the key's rules that moved any of them
would make a re-run sweep train those runs again (``experiments adopt --from-export`` would
no longer find them)."""

from __future__ import annotations

import csv
import io
import zipfile
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from lwh.config import flatten, register_configs
from lwh.identity import run_key
from lwh.tracking.tags import split_overrides

ROOT = Path(__file__).resolve().parents[1]
EXPORTS = sorted((ROOT / "docs" / "results").glob("*.zip"))


def _keyed_runs(path: Path) -> list[tuple[str, str, list[str]]]:
    """(run id, run key, overrides) of each run of an export that has a key."""
    with zipfile.ZipFile(path) as z:
        rows = list(csv.DictReader(io.TextIOWrapper(z.open("tags.csv"), encoding="utf-8")))
    tags: dict[str, dict[str, str]] = {}
    for row in rows:
        tags.setdefault(row["run_id"], {})[row["key"]] = row["value"]
    out = []
    for run_id, t in sorted(tags.items()):
        if "lwh.run_key" not in t:
            continue
        # Tracking and sweep settings are outside the key: leave them out.
        overrides = [
            o
            for o in split_overrides(t["hydra.overrides"])
            if not o.split("=", 1)[0].lstrip("+~").startswith(("tracking.", "sweep."))
        ]
        out.append((run_id, t["lwh.run_key"], overrides))
    return out


def test_the_exports_hold_keyed_runs():
    counts = {p.stem: len(_keyed_runs(p)) for p in EXPORTS}
    # The exports as published: Table I 21, Figs. 6-8 96 + 24 + 27, Fig. 8's reward-scale 9,
    # the torch engine's learning check 2, the autograd learner's 2, PBT against the fixed
    # schedule 24 (3 arms of 8), Table I's tuned POfD 6, Table I's LwH rows on the autograd
    # learner 12 and its A3C rows 6.
    assert counts == {
        "autograd_learning": 2,
        "engine_torch_learning": 2,
        "pbt_lwh_3m": 24,
        "fig6": 96,
        "fig7": 24,
        "fig8": 27,
        "fig8_reward_scale": 9,
        "table1": 21,
        "table1_pop": 0,
        "table1_tuned": 6,
        "table1_autograd": 12,
        "table1_autograd_a3c": 6,
    }


@pytest.mark.parametrize("export", [p for p in EXPORTS if _keyed_runs(p)], ids=lambda p: p.stem)
def test_every_exported_run_keeps_its_key(export, monkeypatch):
    monkeypatch.setenv("LWH_EXPERIMENTS", str(ROOT / "experiments"))
    register_configs()
    changed = []
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        for run_id, key, overrides in _keyed_runs(export):
            now = run_key(flatten(compose("config", overrides=overrides)))
            if now != key:
                changed.append(f"{run_id} ({' '.join(overrides)}): {key} -> {now}")
    assert not changed, "\n".join(changed)


def test_the_overrides_tag_splits_back_into_hydras_overrides():
    tag = (
        "+experiment=pbt_lwh pbt.perturb='sigma_h,beta,lr' seed=1 "
        "sweep.variant='pbt.perturb=\\'sigma_h,lr\\' seed=1' sweep.cell=\"a b\""
    )
    assert split_overrides(tag) == [
        "+experiment=pbt_lwh",
        "pbt.perturb='sigma_h,beta,lr'",
        "seed=1",
        "sweep.variant='pbt.perturb=\\'sigma_h,lr\\' seed=1'",
        'sweep.cell="a b"',
    ]
