"""`python -m experiments adopt`: runs trained before run keys get tagged as their cells'
runs; `--from` copies finished runs of the same config from another experiment, whole, so
that a sweep skips those cells and the experiment stays self-contained."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from mlflow.entities import Metric
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from experiments.adopt import compose_flat
from experiments.adopt import main as adopt
from experiments.status import load_preset, read_runs, sections
from lwh.identity import run_key
from lwh.sweep import expand
from lwh.tracking.copy import COPIED_FROM_TAG
from lwh.tracking.previous import previous_runs


def cell_config(label: str) -> dict:
    """The flat config of a fig7 cell, composed as the sweep composes it."""
    from hydra_plugins.lwh_grid_sweeper.grid_sweeper import hydra_parser

    preset = load_preset("fig7")
    cells = expand(preset.subgrids, preset.params, ["+experiment=fig7"], hydra_parser())
    return compose_flat(next(c for c in cells if c.label == label).overrides)


def _source_run(client: MlflowClient, exp_id: str, flat: dict, tags: dict[str, str], status: str) -> str:
    """A run as training leaves it: the config as params, curves, an artifact."""
    run = client.create_run(exp_id, run_name="lwh-senavo-s0", tags=tags)
    rid = run.info.run_id
    params = sorted((k, str(v)) for k, v in flat.items())
    for i in range(0, len(params), 100):
        for k, v in params[i : i + 100]:
            client.log_param(rid, k, v)
    now = int(time.time() * 1000)
    client.log_batch(
        rid,
        metrics=[Metric("eval/success_rate", 0.1 * i, now + i, 1000 * i) for i in range(1, 8)]
        + [Metric("train/loss", 1.0 / i, now + i, 500 * i) for i in range(1, 1500)],
    )
    client.log_text(rid, '{"x": [1, 2]}', "trajectories/eval.json")
    client.set_terminated(rid, status=status)
    return rid


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    src = client.create_experiment("src", artifact_location=(tmp_path / "art").as_uri())
    return uri, client, src


def test_from_copies_the_finished_run_of_the_same_key_whole_and_only_once(store, capsys):
    uri, client, src = store
    flat = cell_config("prior=senavo sigma_h=0.2 seed=0")
    key = run_key(flat)
    rid = _source_run(
        client, src, flat, {"lwh.run_key": key, "lwh.cell": "other", "run_dir": "/x"}, "FINISHED"
    )
    # An untagged finished run whose params equal the naive cell's config, and a failed
    # run of the senavo key: the latter is never copied.
    naive = cell_config("prior=naive sigma_h=0.2 seed=0")
    untagged = _source_run(client, src, naive, {}, "FINISHED")
    _source_run(client, src, flat, {"lwh.run_key": key}, "FAILED")

    assert adopt(["fig7", "sigma_h=0.2", "seed=0", "--from", "src", "--tracking-uri", uri, "--dry-run"]) == 0
    assert "would copy src/" in capsys.readouterr().out
    assert client.get_experiment_by_name("fig7") is None  # a dry run writes nothing

    assert adopt(["fig7", "sigma_h=0.2", "seed=0", "--from", "src", "--tracking-uri", uri]) == 0
    out = capsys.readouterr().out
    assert f"prior=senavo sigma_h=0.2 seed=0: copied src/{rid} as " in out
    assert f"prior=naive sigma_h=0.2 seed=0: copied src/{untagged} as " in out
    assert "2 of 2 cells given an earlier run" in out

    fig7 = client.get_experiment_by_name("fig7")
    copies = client.search_runs([fig7.experiment_id])
    assert len(copies) == 2
    copy = next(r for r in copies if r.data.tags[COPIED_FROM_TAG] == f"src/{rid}")
    orig = client.get_run(rid)
    assert copy.info.status == "FINISHED"
    assert copy.info.start_time == orig.info.start_time and copy.info.end_time == orig.info.end_time
    assert copy.data.params == orig.data.params
    for metric in ("eval/success_rate", "train/loss"):
        want = [(m.step, m.value, m.timestamp) for m in client.get_metric_history(rid, metric)]
        got = [(m.step, m.value, m.timestamp) for m in client.get_metric_history(copy.info.run_id, metric)]
        assert got == want and len(got) in (7, 1499)
    assert copy.data.tags["lwh.run_key"] == key
    assert copy.data.tags["lwh.cell"] == "prior=senavo sigma_h=0.2 seed=0"
    assert copy.data.tags["lwh.sweep"] == "fig7"
    assert copy.data.tags["run_dir"] == "/x"
    assert copy.info.run_name == "lwh-senavo-s0"
    assert [a.path for a in client.list_artifacts(copy.info.run_id, "trajectories")] == [
        "trajectories/eval.json"
    ]
    # The source experiment is untouched.
    assert len(client.search_runs([src])) == 3
    assert client.get_run(rid).data.tags["lwh.cell"] == "other"

    # What a sweep's reuse check and `status` see: the cell is done.
    assert [p.status for p in previous_runs(uri, "fig7", key)] == ["FINISHED"]
    preset = load_preset("fig7")
    secs = sections(preset, read_runs(uri, "fig7", "fig7"), ["sigma_h=0.2", "seed=0"], time.time())
    assert [r.state for r in secs[0].rows] == ["done", "done"]

    # Again: nothing more is copied.
    assert adopt(["fig7", "sigma_h=0.2", "seed=0", "--from", "src", "--tracking-uri", uri]) == 0
    assert "already has its run" in capsys.readouterr().out
    assert len(client.search_runs([fig7.experiment_id])) == 2


def test_from_refuses_an_unknown_or_the_same_experiment(store):
    uri, _, _ = store
    with pytest.raises(
        SystemExit, match=r"--from: no MLflow experiment 'nope' .* there are \['Default', 'src'\]"
    ):
        adopt(["fig7", "--from", "nope", "--tracking-uri", uri])
    with pytest.raises(SystemExit, match="--from 'fig7' is the preset's own experiment"):
        adopt(["fig7", "--from", "fig7", "--tracking-uri", uri])


def test_without_from_a_missing_experiment_is_named(store):
    uri, _, _ = store
    with pytest.raises(SystemExit, match=r"no MLflow experiment 'fig7' at .*there are \['Default', 'src'\]"):
        adopt(["fig7", "--tracking-uri", uri])


def test_a_failed_own_run_does_not_stop_a_copy_and_a_cut_copy_is_not_the_cells(store, capsys, monkeypatch):
    uri, client, src = store
    flat = cell_config("prior=senavo sigma_h=0.2 seed=0")
    key = run_key(flat)
    rid = _source_run(client, src, flat, {"lwh.run_key": key}, "FINISHED")
    own = client.create_experiment("fig7", artifact_location=(Path.cwd() / "own").as_uri())
    _source_run(client, own, flat, {}, "FAILED")  # untagged, equal params, but FAILED

    # A copy that dies half-way leaves no run tagged with the key.
    import lwh.tracking.copy as copy_module

    real = copy_module.MlflowClient.log_artifacts

    def broken(self, *a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(copy_module.MlflowClient, "log_artifacts", broken)
    with pytest.raises(OSError, match="disk full"):
        adopt(["fig7", "prior=senavo", "sigma_h=0.2", "seed=0", "--from", "src", "--tracking-uri", uri])
    active = client.search_runs([own])
    assert [r.info.status for r in active] == ["FAILED"]
    assert not [r for r in active if r.data.tags.get("lwh.run_key")]

    monkeypatch.setattr(copy_module.MlflowClient, "log_artifacts", real)
    capsys.readouterr()
    args = ["fig7", "prior=senavo", "sigma_h=0.2", "seed=0", "--from", "src", "--tracking-uri", uri]
    assert adopt(args) == 0
    assert f"copied src/{rid} as " in capsys.readouterr().out
    keyed = [r for r in client.search_runs([own]) if r.data.tags.get("lwh.run_key") == key]
    assert [r.info.status for r in keyed] == ["FINISHED"]


def test_copy_run_reads_another_store_and_writes_the_whole_run_into_this_one(store, tmp_path):
    from lwh.tracking.copy import copy_run

    _, source, src = store
    rid = _source_run(source, src, {"algo": "a3c", "seed": 2}, {"lwh.run_key": "k"}, "FINISHED")
    dest = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'other.db'}")
    into = dest.create_experiment("sanity", artifact_location=(tmp_path / "art2").as_uri())
    new = dest.get_run(copy_run(dest, rid, into, source=source))
    orig = source.get_run(rid)
    assert new.info.experiment_id == into and new.info.status == "FINISHED"
    assert new.data.params == {"algo": "a3c", "seed": "2"}
    assert new.data.tags["lwh.run_key"] == "k" and new.data.tags[COPIED_FROM_TAG] == f"src/{rid}"
    for metric in ("eval/success_rate", "train/loss"):
        want = [(m.step, m.value, m.timestamp) for m in source.get_metric_history(rid, metric)]
        assert [
            (m.step, m.value, m.timestamp) for m in dest.get_metric_history(new.info.run_id, metric)
        ] == want
    assert [a.path for a in dest.list_artifacts(new.info.run_id, "trajectories")] == [
        "trajectories/eval.json"
    ]
    assert new.info.start_time == orig.info.start_time
    with pytest.raises(MlflowException):  # the original is not in the destination store
        dest.get_run(rid)


def _trajectory_artifact(client: MlflowClient, rid: str, tmp: Path) -> None:
    """A final evaluation's trajectories as training logs them (3 episodes, 2 successes)."""
    import numpy as np

    path = tmp / "final_trajectories.npz"
    episodes = {f"episode_{k}": np.array([[0.0, 0.0, 1.0], [1.25 * k, 2.5, 3.125]]) for k in range(3)}
    np.savez(path, success=np.array([True, False, True]), **episodes)
    client.log_artifact(rid, str(path), "evaluation")


def _old_store(tmp_path: Path) -> tuple[str, MlflowClient, str]:
    """The store of a machine that is gone: its URI, a client, its fig7 experiment's id."""
    uri = f"sqlite:///{tmp_path / 'old.db'}"
    client = MlflowClient(tracking_uri=uri)
    return uri, client, client.create_experiment("fig7", artifact_location=(tmp_path / "old_art").as_uri())


def _export_of(uri: str, path: Path) -> Path:
    from analysis.export import export
    from analysis.load import load

    export(load(uri, ["fig7"]), path)
    return path


def test_from_export_restores_the_finished_runs_of_missing_cells_only(tmp_path, monkeypatch, capsys):
    """A grid going on on a new machine: the old machine's store is gone, its export is not."""
    from analysis.export import read_export, read_exports
    from analysis.load import load

    monkeypatch.chdir(tmp_path)
    old_uri, old, exp = _old_store(tmp_path)
    senavo = cell_config("prior=senavo sigma_h=0.2 seed=0")
    naive = cell_config("prior=naive sigma_h=0.2 seed=0")
    done = _source_run(old, exp, senavo, {"lwh.run_key": run_key(senavo), "run_dir": "/gone"}, "FINISHED")
    _trajectory_artifact(old, done, tmp_path)
    # The naive cell was still training when the old machine went: it is not restored.
    _source_run(old, exp, naive, {"lwh.run_key": run_key(naive)}, "RUNNING")
    file = _export_of(old_uri, tmp_path / "fig7.zip")

    uri = f"sqlite:///{tmp_path / 'new.db'}"
    args = ["fig7", "sigma_h=0.2", "seed=0", "--from-export", str(file), "--tracking-uri", uri]
    assert adopt([*args, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"prior=senavo sigma_h=0.2 seed=0: would restore {file}#{done}" in out
    assert (
        "prior=naive sigma_h=0.2 seed=0: no matching run; the export has it RUNNING only "
        "(not restored: the sweep trains it)"
    ) in out
    assert MlflowClient(tracking_uri=uri).get_experiment_by_name("fig7") is None  # dry: nothing written

    assert adopt(args) == 0
    out = capsys.readouterr().out
    assert f"prior=senavo sigma_h=0.2 seed=0: restored {file}#{done} as " in out
    assert f"creating MLflow experiment 'fig7' at {uri}" in out
    assert "1 of 2 cells given an earlier run" in out
    client = MlflowClient(tracking_uri=uri)
    fig7 = client.get_experiment_by_name("fig7")
    (restored,) = client.search_runs([fig7.experiment_id])
    orig = old.get_run(done)
    assert restored.info.status == "FINISHED" and restored.info.run_name == "lwh-senavo-s0"
    assert (restored.info.start_time, restored.info.end_time) == (orig.info.start_time, orig.info.end_time)
    assert restored.data.params == orig.data.params
    assert restored.data.tags["lwh.run_key"] == run_key(senavo)
    assert restored.data.tags["lwh.cell"] == "prior=senavo sigma_h=0.2 seed=0"
    assert restored.data.tags["run_dir"] == "/gone"
    assert restored.data.tags[COPIED_FROM_TAG] == f"export:{file}#{done}"
    for metric in ("eval/success_rate", "train/loss"):
        want = [(m.step, m.value) for m in old.get_metric_history(done, metric)]
        got = [(m.step, m.value) for m in client.get_metric_history(restored.info.run_id, metric)]
        assert got == want and len(got) in (7, 1499)
        assert {m.timestamp for m in client.get_metric_history(restored.info.run_id, metric)} == {
            orig.info.end_time
        }

    # The analysis reads the restored run as the exported one, trajectories included.
    again = load(uri, ["fig7"])
    want = read_export(file)
    rid = restored.info.run_id
    assert (
        again.trajectories_of([rid])
        .drop(columns="run_id")
        .equals(want.trajectories_of([done]).drop(columns="run_id"))
    )
    assert list(again.trajectories_of([rid]).groupby("episode")["success"].first()) == [True, False, True]
    cols = ["status", "algo", "prior", "sigma_h", "seed", "budget", "start_time", "end_time", "run_dir"]
    assert again.runs[cols].equals(want.runs[want.runs["run_id"] == done][cols].reset_index(drop=True))

    # The sweep's reuse check skips the cell; status sees it done and the naive one missing.
    assert [p.status for p in previous_runs(uri, "fig7", run_key(senavo))] == ["FINISHED"]
    secs = sections(
        load_preset("fig7"), read_runs(uri, "fig7", "fig7"), ["sigma_h=0.2", "seed=0"], time.time()
    )
    assert sorted(r.state for r in secs[0].rows) == ["done", "missing"]

    # Again: the cell has its run; nothing is restored twice.
    assert adopt(args) == 0
    assert "prior=senavo sigma_h=0.2 seed=0: already has its run" in capsys.readouterr().out
    assert len(client.search_runs([fig7.experiment_id])) == 1

    # The new store exported again and read beside the old export: the restored run stands
    # for its original (counted once); the run that had not finished stays as it was.
    second = _export_of(uri, tmp_path / "fig7_again.zip")
    both = read_exports([file, second])
    assert sorted(both.runs["run_id"]) == sorted(
        [rid, want.runs.loc[want.runs["status"] == "RUNNING", "run_id"].item()]
    )


def test_a_cell_whose_only_run_was_cut_short_takes_the_exported_finished_one(tmp_path, monkeypatch, capsys):
    """A sweep started before adopt (or beside it) tagged the cell with a newer run that did
    not finish: the restored run, older by its start time, still settles the cell."""
    from types import SimpleNamespace

    from lwh.train.reuse import decide as _reuse

    monkeypatch.chdir(tmp_path)
    old_uri, old, exp = _old_store(tmp_path)
    senavo = cell_config("prior=senavo sigma_h=0.2 seed=0")
    key = run_key(senavo)
    done = _source_run(old, exp, senavo, {"lwh.run_key": key}, "FINISHED")
    file = _export_of(old_uri, tmp_path / "fig7.zip")
    uri = f"sqlite:///{tmp_path / 'new.db'}"
    client = MlflowClient(tracking_uri=uri)
    own = client.create_experiment("fig7", artifact_location=(tmp_path / "art").as_uri())
    cell = {"lwh.run_key": key, "lwh.cell": "prior=senavo sigma_h=0.2 seed=0", "run_dir": "/elsewhere"}
    _source_run(client, own, senavo, cell, "KILLED")  # newer, cut short, its directory not here
    args = ["fig7", "prior=senavo", "sigma_h=0.2", "seed=0", "--tracking-uri", uri]
    s = SimpleNamespace(tracking_uri=uri, experiment="fig7")
    assert _reuse(s, key, tmp_path, retire=False).action == "train"

    assert adopt(args) == 0  # without an export: the cell has its (unfinished) run
    assert "already has its run" in capsys.readouterr().out
    assert adopt([*args, "--from-export", str(file)]) == 0
    assert f"restored {file}#{done} as " in capsys.readouterr().out
    assert [p.status for p in previous_runs(uri, "fig7", key)] == ["KILLED", "FINISHED"]  # newest first
    assert _reuse(s, key, tmp_path, retire=False).action == "skip"
    secs = sections(
        load_preset("fig7"),
        read_runs(uri, "fig7", "fig7"),
        ["prior=senavo", "sigma_h=0.2", "seed=0"],
        time.time(),
    )
    assert [r.state for r in secs[0].rows] == ["done"]
    assert adopt([*args, "--from-export", str(file)]) == 0
    assert "already has its run" in capsys.readouterr().out


def test_from_export_takes_a_run_from_the_file_exported_last(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    old_uri, old, exp = _old_store(tmp_path)
    senavo = cell_config("prior=senavo sigma_h=0.2 seed=0")
    rid = _source_run(old, exp, senavo, {"lwh.run_key": run_key(senavo)}, "RUNNING")
    first = _export_of(old_uri, tmp_path / "a.zip")  # exported while it trained
    old.set_terminated(rid, status="FINISHED")
    time.sleep(1.1)  # exported_at has one-second resolution
    last = _export_of(old_uri, tmp_path / "b.zip")
    uri = f"sqlite:///{tmp_path / 'new.db'}"
    args = ["fig7", "prior=senavo", "sigma_h=0.2", "seed=0", "--tracking-uri", uri]
    assert adopt([*args, "--from-export", str(first), "--dry-run"]) == 0
    assert "no matching run" in capsys.readouterr().out  # a.zip has it RUNNING: not restored
    assert adopt([*args, "--from-export", str(last), "--from-export", str(first), "--dry-run"]) == 0
    assert f"would restore {last}#{rid}" in capsys.readouterr().out  # the order given does not matter
    assert adopt([*args, "--from-export", str(first), "--from-export", str(last)]) == 0
    assert f"restored {last}#{rid} as " in capsys.readouterr().out


def test_from_export_refuses_a_missing_file_or_one_that_is_not_an_export(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path / 'new.db'}"
    with pytest.raises(SystemExit, match=r"--from-export: no file .*nope\.zip"):
        adopt(["fig7", "--from-export", str(tmp_path / "nope.zip"), "--tracking-uri", uri])
    (tmp_path / "notes.zip").write_text("not a zip")
    with pytest.raises(SystemExit, match=r"--from-export: .*notes\.zip is not an analysis export"):
        adopt(["fig7", "--from-export", str(tmp_path / "notes.zip"), "--tracking-uri", uri])


def test_a_restore_cut_short_leaves_no_run_for_the_cell(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    old_uri, old, exp = _old_store(tmp_path)
    senavo = cell_config("prior=senavo sigma_h=0.2 seed=0")
    rid = _source_run(old, exp, senavo, {"lwh.run_key": run_key(senavo)}, "FINISHED")
    _trajectory_artifact(old, rid, tmp_path)
    file = _export_of(old_uri, tmp_path / "fig7.zip")
    uri = f"sqlite:///{tmp_path / 'new.db'}"
    args = [
        "fig7",
        "prior=senavo",
        "sigma_h=0.2",
        "seed=0",
        "--from-export",
        str(file),
        "--tracking-uri",
        uri,
    ]

    def broken(self, *a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(MlflowClient, "log_artifact", broken)
    with pytest.raises(OSError, match="disk full"):
        adopt(args)
    assert previous_runs(uri, "fig7", run_key(senavo)) == []  # the partial run is deleted, untagged
    # Cut short where even the delete fails (or by kill -9): the partial run stays active,
    # never keyed, marked from its first write, and the next adopt restores past it.
    monkeypatch.setattr(MlflowClient, "delete_run", broken)
    with pytest.raises(OSError, match="disk full"):
        adopt(args)
    client = MlflowClient(tracking_uri=uri)
    fig7 = client.get_experiment_by_name("fig7")
    (partial,) = client.search_runs([fig7.experiment_id])
    assert partial.info.status == "RUNNING" and "lwh.run_key" not in partial.data.tags
    assert partial.data.tags[COPIED_FROM_TAG] == f"export:{file}#{rid}"
    assert partial.data.params == old.get_run(rid).data.params  # equal params, yet not adopted
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    assert adopt(args) == 0
    out = capsys.readouterr().out
    assert f"restored {file}#{rid} as " in out and "adopted" not in out
    assert [p.status for p in previous_runs(uri, "fig7", run_key(senavo))] == ["FINISHED"]
