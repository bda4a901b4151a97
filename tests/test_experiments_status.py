"""``python -m experiments status``: which cells a report lists, from runs' recorded sweeps."""

from __future__ import annotations

import json

from experiments.status import RunRecord, eta_line, load_preset, sections, trained_span, union_length


def record(cell: str, args: list[str], status: str = "FINISHED", variant: str = "") -> RunRecord:
    tags = {"lwh.variant": variant, "lwh.cell": cell, "lwh.sweep_args": json.dumps(args)}
    return RunRecord(run_id=cell, status=status, start_time_ms=0, tags=tags)


def states(section) -> dict[str, str]:
    return {row.cell: row.state for row in section.rows}


def test_the_preset_as_it_is_lists_its_whole_grid_past_a_narrowed_sweep():
    # Fig. 8 trained one prior at a time: the report is of all 27 cells, not the 15 its
    # first sweep (prior=senavo, which also holds A3C's 3) asked for.
    preset = load_preset("fig8")
    done = record("algo=lwh prior=senavo sigma_h=0.2 seed=0", ["prior=senavo", "hydra.launcher.processes=1"])
    (only,) = sections(preset, [done], [], now=0.0)
    rows = states(only)
    assert len(rows) == 27
    assert rows["algo=lwh prior=senavo sigma_h=0.2 seed=0"] == "done"
    assert rows["algo=lwh prior=naive sigma_h=0.5 seed=2"] == "missing"
    assert list(rows.values()).count("missing") == 26
    assert list(rows)[-3:] == ["algo=a3c seed=0", "algo=a3c seed=1", "algo=a3c seed=2"]
    assert eta_line(only) == "364,000,000 env steps left; no measured rate yet"


def test_a_sweep_that_extends_the_grid_keeps_to_its_cells():
    # seed=3 is off fig7's grid: a change, not a narrowing, so the report is of its 8 cells
    # (the grid's 24 at seeds 0-2 were never asked for).
    preset = load_preset("fig7")
    runs = [record("prior=senavo sigma_h=0.2 seed=3", ["seed=3"])]
    (only,) = sections(preset, runs, [], now=0.0)
    assert [r.cell for r in only.rows][:2] == [
        "prior=senavo sigma_h=0.2 seed=3",
        "prior=senavo sigma_h=0.3 seed=3",
    ]
    assert len(only.rows) == 8


def test_only_the_preset_as_it_is_gets_the_whole_grid():
    preset = load_preset("fig7")
    runs = [
        record("prior=senavo sigma_h=0.2 seed=0", ["prior=senavo"]),
        record("prior=naive sigma_h=0.2 seed=0", ["seed=0", "algo.lr=0.0003"], variant="algo.lr=0.0003"),
    ]
    as_is, other = sections(preset, runs, [], now=0.0)
    assert (as_is.variant, len(as_is.rows)) == ("", 24)
    assert (other.variant, len(other.rows)) == ("algo.lr=0.0003", 8)
    assert states(other)["prior=naive sigma_h=0.2 seed=0"] == "done"


def test_another_setting_lists_the_cells_its_sweeps_asked_for():
    preset = load_preset("fig7")
    tiny = ["seed=0", "train.total_steps=2000"]
    runs = [record("prior=senavo sigma_h=0.2 seed=0", tiny, variant="train.total_steps=2000")]
    (only,) = sections(preset, runs, [], now=0.0)
    assert only.variant == "train.total_steps=2000" and only.total_steps == 2000
    assert len(only.rows) == 8  # 2 priors x 4 sigma_h at seed 0, not the grid's 24


def test_explicit_overrides_report_that_sweep_only():
    preset = load_preset("fig8")
    runs = [record("algo=lwh prior=senavo sigma_h=0.2 seed=0", ["prior=senavo"])]
    (only,) = sections(preset, runs, ["prior=naive"], now=0.0)
    assert len(only.rows) == 15 and set(states(only).values()) == {"missing"}


def test_a_cells_finished_run_outranks_a_newer_one_that_did_not_finish():
    # A run restored from an export keeps its old start time; a later attempt was cut short.
    preset = load_preset("fig7")
    cell = "prior=senavo sigma_h=0.2 seed=0"
    restored = record(cell, [])
    stale = RunRecord(run_id="later", status="KILLED", start_time_ms=10**12, tags=dict(restored.tags))
    for runs in ([restored, stale], [stale, restored]):
        (only,) = sections(preset, runs, [], now=0.0)
        assert states(only)[cell] == "done"
    (only,) = sections(preset, [stale], [], now=0.0)
    assert states(only)[cell] == "killed"


def test_the_eta_from_finished_runs_counts_overlapping_training_once():
    # Two runs trained side by side over [100, 1500] s and [800, 2200] s, 1.4e7 steps each:
    # the machine did 2.8e7 steps in 2100 s, 13,333 env-steps/s, not 10,000 one at a time.
    preset = load_preset("fig7")
    done = []
    for i, (start, end) in enumerate([(100, 1500), (800, 2200)]):
        r = record(f"prior=senavo sigma_h=0.{i + 2} seed=0", [])
        r.start_time_ms = start * 1000
        r.tags["lwh.progress"] = json.dumps(
            {"steps": 14_000_000, "total": 14_000_000, "fps": 10_000, "time": end}
        )
        done.append(r)
    (only,) = sections(preset, done, [], now=3000.0)
    assert [row.state for row in only.rows].count("done") == 2 and len(only.rows) == 24
    assert eta_line(only) == (
        "308,000,000 env steps left; ETA 6.4 h at the 2 finished runs' combined 13,333 env-steps/s "
        "(28,000,000 steps in the 35 min they trained, overlaps counted once), if the rest train as they did"
    )
    # A heartbeat that records where its process took the run on (start_steps): the span is
    # that process's, so a resumed run's downtime is not counted. Seed 0.2 was resumed at 7e6
    # steps and trained [9300, 10000] s; seed 0.3 trained [9100, 10500]: 2.1e7 steps in 1400 s.
    for r, (start_steps, end) in zip(done, [(7_000_000, 10_000), (0, 10_500)], strict=True):
        r.start_time_ms = 1000
        r.tags["lwh.progress"] = json.dumps(
            {"steps": 14_000_000, "total": 14_000_000, "fps": 10_000, "time": end, "start_steps": start_steps}
        )
    assert trained_span(done[0]) == (9300.0, 10000.0, 7_000_000)
    assert eta_line(only) == (
        "308,000,000 env steps left; ETA 5.7 h at the 2 finished runs' combined 15,000 env-steps/s "
        "(21,000,000 steps in the 23 min they trained, overlaps counted once), if the rest train as they did"
    )
    # An old heartbeat (no start_steps) of a run without a start time has no span.
    done[0].start_time_ms = 0
    done[0].tags["lwh.progress"] = json.dumps(
        {"steps": 14_000_000, "total": 14_000_000, "fps": 10_000, "time": 9}
    )
    assert trained_span(done[0]) is None
    # Without heartbeat times, the median per-run rate, one run at a time.
    for r in done:
        r.tags["lwh.progress"] = json.dumps({"steps": 14_000_000, "total": 14_000_000, "fps": 10_000})
    assert eta_line(only) == (
        "308,000,000 env steps left; ETA 8.6 h at 10,000 env-steps/s per run (the finished runs' median), "
        "one run at a time"
    )


def test_union_length():
    assert union_length([]) == 0.0
    assert union_length([(0, 100), (50, 150)]) == 150.0
    assert union_length([(20, 30), (0, 10)]) == 20.0
    assert union_length([(0, 100), (10, 20), (90, 120)]) == 120.0
