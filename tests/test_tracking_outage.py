"""A tracking store that goes away does not stop training, and loses nothing it comes back for."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time

import pytest
import requests.exceptions
import sqlalchemy.exc
from budget import budget
from mlflow.entities import Metric
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE, TEMPORARILY_UNAVAILABLE
from mlflow.tracking import MlflowClient
from mlflow_server import MlflowServer, free_port
from running import ROOT, start_training

import lwh.tracking.mlflow_tracker as mt
import lwh.tracking.store as store
from lwh.tracking.mlflow_tracker import MlflowTracker
from lwh.tracking.store import TrackingUnavailableError, is_transient, prepare_store

KEYS = ("train/episode_return", "loss/policy", "eval/success_rate")
LOGGER = "lwh.tracking"  # the tracker and its outage writer (lwh.tracking.outage) log under it


def _value(key: int, step: int) -> float:
    return key * 100_000 + step + 0.5


def _log_steps(tracker: MlflowTracker, lo: int, hi: int) -> float:
    """Log every key at steps lo..hi-1 as a training loop does; the longest call's seconds."""
    longest = 0.0
    for step in range(lo, hi):
        t0 = time.monotonic()
        tracker.log_metrics({k: _value(i, step) for i, k in enumerate(KEYS)}, step)
        longest = max(longest, time.monotonic() - t0)
        time.sleep(0.002)  # a training step
    return longest


def _assert_every_point_once(client: MlflowClient, run_id: str, steps: int) -> None:
    for i, key in enumerate(KEYS):
        history = sorted(client.get_metric_history(run_id, key), key=lambda m: m.step)
        assert [(m.step, m.value) for m in history] == [(s, _value(i, s)) for s in range(steps)], key


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = MlflowServer(tmp_path_factory.mktemp("outage_server"))
    yield srv
    srv.kill()


@pytest.fixture(scope="module")
def sqlite_uri(tmp_path_factory):
    """One local store for the tests that need no server (creating one costs ~5 s)."""
    root = tmp_path_factory.mktemp("sqlite_store")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    prepare_store(uri, "lwh", root / "mlruns")
    return uri


def _messages(caplog, needle: str) -> list[str]:
    return [r.getMessage() for r in caplog.records if needle in r.getMessage()]


@pytest.mark.e2e  # a real mlflow server killed and restarted; fast: the sqlite tests below
def test_a_server_outage_buffers_everything_and_writes_it_once_after(server, tmp_path, caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    if not server.running:
        server.start()
    tracker = MlflowTracker(server.uri, "lwh", tmp_path / "mlruns", "outage", {"phase": "start"},
                            flush_every_s=0.05, retry_every_s=0.5)  # fmt: skip
    tracker.log_params({"seed": 0})
    _log_steps(tracker, 0, 100)
    tracker.flush()

    server.kill()
    t0 = time.monotonic()
    longest = _log_steps(tracker, 100, 300)  # flushes fail: nothing raises, nothing is lost
    tracker.set_tags({"phase": "outage"})
    note = tmp_path / "note.txt"
    note.write_text("written during the outage\n")
    tracker.log_artifact(note, "notes")
    tracker.flush()
    outage_s = time.monotonic() - t0
    # The first failed write retries for ~2.6 s; later flushes wait for the retry time.
    assert longest < 15 and outage_s < 30, (longest, outage_s)
    warnings = _messages(caplog, "unreachable since")
    assert len(warnings) == 1, warnings  # once per outage
    assert server.uri in warnings[0] and "metric points buffered, retrying" in warnings[0]
    assert not _messages(caplog, "reachable again")

    server.start()  # same port, same backend store
    deadline = time.monotonic() + 60
    while not _messages(caplog, "reachable again") and time.monotonic() < deadline:
        tracker.flush()  # as training goes on flushing; tried once the retry time has come
        time.sleep(0.2)
    assert len(_messages(caplog, "reachable again")) == 1
    tracker.close()

    client = MlflowClient(server.uri)
    run = client.get_run(tracker.run_id)
    assert run.info.status == "FINISHED"
    _assert_every_point_once(client, tracker.run_id, 300)
    assert run.data.tags["phase"] == "outage"
    assert run.data.tags["tracking.outages"] == "1"
    assert run.data.tags["tracking.buffered_max"] == str(200 * len(KEYS))
    assert [a.path for a in client.list_artifacts(tracker.run_id, "notes")] == ["notes/note.txt"]


@pytest.mark.e2e  # a real mlflow server killed and restarted; fast: the sqlite tests below
def test_close_retries_then_names_what_it_could_not_write(server, tmp_path, caplog, monkeypatch):
    monkeypatch.setattr(mt, "CLOSE_RETRY_DELAYS_S", (0.2, 0.4))
    if not server.running:
        server.start()
    tracker = MlflowTracker(server.uri, "lwh", tmp_path / "mlruns", "gives-up", {}, flush_every_s=60.0)
    _log_steps(tracker, 0, 50)  # buffered, not written yet
    server.kill()
    t0 = time.monotonic()
    tracker.close()  # returns: the other runs of a population still close
    assert time.monotonic() - t0 < 30
    errors = [r for r in caplog.records if r.levelno == logging.ERROR and r.name.startswith(LOGGER)]
    assert len(errors) == 1
    assert f"{50 * len(KEYS)} metric points" in errors[0].getMessage()
    assert "were not written" in errors[0].getMessage()

    # The store comes back: a run started now writes at once. Its start proved the store up,
    # so it does not wait for the retry time the given-up run left (its retry_every_s is 60 s).
    server.start()
    caplog.clear()
    after = MlflowTracker(server.uri, "lwh", tmp_path / "mlruns", "after", {}, flush_every_s=60.0)
    _log_steps(after, 0, 10)
    after.flush()
    assert not _messages(caplog, "unreachable since")
    _assert_every_point_once(MlflowClient(server.uri), after.run_id, 10)
    after.close()


def test_a_store_down_at_the_start_is_a_clear_error_naming_it(tmp_path):
    uri = f"http://127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    with pytest.raises(TrackingUnavailableError, match=f"tracking store {uri} is unreachable"):
        MlflowTracker(uri, "lwh", tmp_path / "mlruns", "nowhere", {})
    assert time.monotonic() - t0 < 30  # not MLflow's default of minutes of retries


def test_transient_errors_are_told_from_refusals():
    assert is_transient(MlflowException("database is locked", error_code=TEMPORARILY_UNAVAILABLE))
    assert is_transient(MlflowException("API request to http://h failed with exception ..."))  # 500
    assert is_transient(sqlalchemy.exc.OperationalError("INSERT", {}, Exception("database is locked")))
    assert is_transient(ConnectionRefusedError())
    assert not is_transient(MlflowException("bad key", error_code=INVALID_PARAMETER_VALUE))
    assert not is_transient(FileNotFoundError("no such file"))
    assert not is_transient(ValueError("a bug"))


def test_a_timeout_is_not_retried_in_place_a_refused_connection_is(monkeypatch):
    monkeypatch.setattr(store, "WRITE_BACKOFF_S", 0.0)
    calls = []

    def write(err):
        calls.append(err)
        raise err

    timeout = MlflowException("API request to http://h failed with timeout exception")
    timeout.__cause__ = requests.exceptions.ReadTimeout()
    for err, expected in ((timeout, 1), (ConnectionRefusedError(), store.WRITE_ATTEMPTS)):
        calls.clear()
        with pytest.raises(type(err)):
            store.retry_transient(write, err)
        assert len(calls) == expected


class _Flaky:
    """Wraps an MlflowClient; log_batch fails with 'database is locked' while ``failing``."""

    def __init__(self, client: MlflowClient):
        self.client, self.failing, self.calls = client, 0, 0

    def log_batch(self, *args, **kwargs):
        self.calls += 1
        if self.failing > 0:
            self.failing -= 1
            raise MlflowException("database is locked", error_code=TEMPORARILY_UNAVAILABLE)
        return self.client.log_batch(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.client, name)


def test_sqlite_busy_is_retried_in_place_and_a_long_outage_drops_the_oldest(
    sqlite_uri, tmp_path, caplog, monkeypatch
):
    caplog.set_level(logging.INFO, logger=LOGGER)
    monkeypatch.setattr(store, "WRITE_BACKOFF_S", 0.01)
    monkeypatch.setattr(mt, "MAX_BUFFERED_POINTS", 30)
    uri = sqlite_uri
    tracker = MlflowTracker(uri, "lwh", tmp_path / "mlruns", "busy", {}, flush_every_s=0.0, retry_every_s=0.0)
    flaky = _Flaky(tracker.client)
    tracker.client = flaky

    flaky.failing = store.WRITE_ATTEMPTS - 1  # busy, then free: written, no outage
    tracker.log_metrics({"a": 1.0}, 0)
    assert flaky.calls == store.WRITE_ATTEMPTS and not _messages(caplog, "unreachable since")

    flaky.failing = 10**9  # an outage: 40 steps of one key, 30 kept
    for step in range(1, 41):
        tracker.log_metrics({"a": float(step)}, step)
    assert len(_messages(caplog, "unreachable since")) == 1
    assert len(_messages(caplog, "dropping the oldest")) == 1
    flaky.failing = 0
    tracker.close()

    client = MlflowClient(uri)
    history = sorted(client.get_metric_history(tracker.run_id, "a"), key=lambda m: m.step)
    assert [m.step for m in history] == [0, *range(11, 41)]  # steps 1-10 dropped, in order
    tags = client.get_run(tracker.run_id).data.tags
    assert tags["tracking.outages"] == "1" and tags["tracking.dropped_points"] == "10"
    assert tags["tracking.buffered_max"] == "30"


def test_a_refused_batch_raises_and_is_not_retried_forever(sqlite_uri, tmp_path):
    uri = sqlite_uri
    tracker = MlflowTracker(uri, "lwh", tmp_path / "mlruns", "refused", {}, flush_every_s=60.0)
    tracker._buffer.append(Metric("", 1.0, 0, 0))  # an empty key: the store refuses it
    with pytest.raises(MlflowException):
        tracker.flush()
    tracker.log_metrics({"b": 2.0}, 0)
    tracker.close()
    assert [m.value for m in MlflowClient(uri).get_metric_history(tracker.run_id, "b")] == [2.0]


def _histories(client: MlflowClient, run_id: str) -> dict[str, list[tuple[int, float]]]:
    keys = client.get_run(run_id).data.metrics
    return {k: sorted((m.step, m.value) for m in client.get_metric_history(run_id, k)) for k in keys}


@pytest.mark.e2e  # run.py against a real mlflow server, killed during an outage and resumed
def test_a_run_killed_9_during_an_outage_loses_no_metric_point(server, tmp_path):
    """The server goes down after the first checkpoint; the run trains on through two more
    checkpoints and is killed -9. With the server back, the same command resumes it: the
    run's metric histories equal those of the same run trained without trouble, every point
    once (none lost, none twice)."""
    if not server.running:
        server.start()
    args = [*budget(steps=48_000, log_every=1600, checkpoint_every=8000, eval_every=16_000, episodes=2,
                    max_steps=40),
            f"tracking.tracking_uri={server.uri}", "tracking.flush_every_s=0.5"]  # fmt: skip
    run_args = ["tracking.experiment=killed"]  # the server's store is the module's
    run_dir = tmp_path / "run"
    ckpt = run_dir / "checkpoints" / "last.pt"
    proc, log = start_training([*args, *run_args, f"hydra.run.dir={run_dir}"], tmp_path, lines=0)
    deadline = time.monotonic() + 120
    while not ckpt.is_file() and time.monotonic() < deadline:
        time.sleep(0.05)
    server.kill()
    first = ckpt.stat().st_mtime_ns
    seen = 0
    while seen < 2 and time.monotonic() < deadline and proc.poll() is None:  # two checkpoints more
        mtime = ckpt.stat().st_mtime_ns if ckpt.is_file() else first
        if mtime != first:
            seen, first = seen + 1, mtime
        time.sleep(0.02)
    assert proc.poll() is None, log.read_text()[-3000:]
    proc.kill()  # -9, mid-outage
    proc.wait(timeout=60)
    spools = list(run_dir.glob("tracking_spool.*.jsonl"))
    assert len(spools) == 1, log.read_text()[-3000:]

    server.start()
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    reference = [f"hydra.run.dir={tmp_path / 'ref'}", "tracking.experiment=ref"]
    for more in ([*run_args, f"hydra.run.dir={run_dir}"], reference):
        out = subprocess.run([sys.executable, str(ROOT / "run.py"), *args, *more], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=300)  # fmt: skip
        assert out.returncode == 0, out.stderr[-3000:]
    assert not list(run_dir.glob("tracking_spool.*.jsonl"))  # all written, so removed

    client = MlflowClient(server.uri)
    (run,) = client.search_runs([client.get_experiment_by_name("killed").experiment_id])
    (ref,) = client.search_runs([client.get_experiment_by_name("ref").experiment_id])
    assert run.info.status == "FINISHED" and run.data.tags["resumed"] == "1"
    got, want = _histories(client, run.info.run_id), _histories(client, ref.info.run_id)
    assert sorted(got) == sorted(want)
    for key in want:  # timings differ; the steps never, and the learning not at all
        assert [s for s, _ in got[key]] == [s for s, _ in want[key]], key
        if key != "train/fps":
            assert got[key] == want[key], key
