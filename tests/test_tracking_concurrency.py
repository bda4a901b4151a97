"""Eight processes write to one sqlite store at once: every point, param and artifact lands."""

from __future__ import annotations

import multiprocessing
import time
import traceback
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from lwh.tracking.mlflow_tracker import MlflowTracker
from lwh.tracking.store import prepare_store

WORKERS = 8
KEYS = ("eval/success_rate", "train/episode_return", "loss/policy", "loss/value")
STEPS = 150
PARAMS = 30
FLUSH_EVERY_S = 0.1  # with STEP_S: a metric batch every <= 10 steps, 15 or more per process
STEP_S = 0.01


def _value(worker: int, key: int, step: int) -> float:
    """A value that names its worker, key and step (exact in float64)."""
    return worker * 1_000_000 + key * 10_000 + step + 0.25


def _worker(worker: int, uri: str, root: str, ready, barrier, results) -> None:
    try:
        import mlflow.store.tracking.sqlalchemy_store  # noqa: F401 - its ~3 s import while the store is prepared

        ready.wait(timeout=120)
        tracker = MlflowTracker(uri, "lwh", Path(root) / "mlruns", f"w{worker}", {"worker": str(worker)},
                                flush_every_s=FLUSH_EVERY_S)  # fmt: skip
        batches = 0
        log_batch = tracker.client.log_batch

        def counted(*args, **kwargs):
            nonlocal batches
            batches += 1
            return log_batch(*args, **kwargs)

        tracker.client.log_batch = counted
        tracker.log_params({f"p{j}": f"{worker}-{j}" for j in range(PARAMS)})
        note = Path(root) / f"note_{worker}.txt"
        note.write_text(f"worker {worker}\n")
        barrier.wait(timeout=120)  # every process starts writing at the same moment
        for step in range(STEPS):
            tracker.log_metrics({k: _value(worker, i, step) for i, k in enumerate(KEYS)}, step)
            if step % 50 == 0:
                tracker.log_artifact(note, f"notes/{step}")
            time.sleep(STEP_S)  # a training step between logs, so that flushes are spread
        tracker.close()
        results.put((worker, batches, None))
    except BaseException:
        results.put((worker, 0, traceback.format_exc()))
        raise


@pytest.mark.e2e  # eight writer processes; in process: test_tracking_outage's sqlite-busy test
def test_eight_processes_on_one_sqlite_store_lose_nothing(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    ctx = multiprocessing.get_context("spawn")
    ready, barrier, results = ctx.Event(), ctx.Barrier(WORKERS), ctx.Queue()
    args = (uri, str(tmp_path), ready, barrier, results)
    procs = [ctx.Process(target=_worker, args=(w, *args)) for w in range(WORKERS)]
    t0 = time.monotonic()
    try:
        for p in procs:
            p.start()
        prepare_store(uri, "lwh", tmp_path / "mlruns")  # as the launcher does, before any job
        ready.set()
        reports = [results.get(timeout=max(1.0, 170 - (time.monotonic() - t0))) for _ in procs]
        for p in procs:
            p.join(timeout=30)
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
                p.join()
    failures = [f"worker {w}:\n{err}" for w, _, err in reports if err]
    assert not failures, "\n".join(failures)
    assert [p.exitcode for p in procs] == [0] * WORKERS
    assert min(n for _, n, _ in reports) >= 10  # many small batches, written while the others write

    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert sorted(r.data.tags["worker"] for r in runs) == sorted(str(w) for w in range(WORKERS))
    total = 0
    for r in runs:
        w = int(r.data.tags["worker"])
        assert r.info.status == "FINISHED"
        assert r.data.params == {f"p{j}": f"{w}-{j}" for j in range(PARAMS)}
        for i, key in enumerate(KEYS):
            history = sorted(client.get_metric_history(r.info.run_id, key), key=lambda m: m.step)
            assert [(m.step, m.value) for m in history] == [(s, _value(w, i, s)) for s in range(STEPS)]
            total += len(history)
        notes = [a.path for a in client.list_artifacts(r.info.run_id, "notes")]
        assert notes == ["notes/0", "notes/100", "notes/50"]
        local = client.download_artifacts(r.info.run_id, f"notes/100/note_{w}.txt", str(tmp_path / f"dl{w}"))
        assert Path(local).read_text() == f"worker {w}\n"
    assert total == WORKERS * len(KEYS) * STEPS
