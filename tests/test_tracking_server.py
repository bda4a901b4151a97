"""A team's MLflow server with basic-auth: a sweep lands on it over HTTP, strangers are
refused, and the password lands nowhere."""

from __future__ import annotations

import base64
import os
import secrets
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from budget import budget
from hydra import compose, initialize_config_dir
from mlflow.exceptions import MlflowException
from mlflow.server import get_app_client
from mlflow.tracking import MlflowClient
from mlflow_server import MlflowServer

from lwh.config import ConfigError, register_configs, validate
from lwh.tracking.mlflow_tracker import MlflowTracker
from lwh.train import train

ROOT = Path(__file__).resolve().parents[1]
BUDGET = budget(steps=2000, eval_every=2000, episodes=3, num_envs=4)
SEEDS = (0, 1, 2, 3)
EPISODE_METRICS = ("train/episode_return", "train/success_rate", "train/episodes")
USER, PASSWORD = "alice", "pw-" + secrets.token_urlsafe(12)
ADMIN_PASSWORD = "admin-" + secrets.token_urlsafe(12)

register_configs()

#: Long end-to-end checks (a basic-auth mlflow server and a sweep onto it);
#: without a server: test_tracking_credentials.
pytestmark = pytest.mark.e2e


def _cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def _env(**extra: str) -> dict[str, str]:
    """The test's environment without any MLflow client settings, plus ``extra``."""
    return {**{k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}, **extra}


@pytest.fixture(scope="module")
def team(tmp_path_factory):
    """A basic-auth server (its own backend, auth and artifact stores) with a user alice."""
    root = tmp_path_factory.mktemp("team_server")
    ini = root / "basic_auth.ini"
    ini.write_text(
        "[mlflow]\n"
        "default_permission = READ\n"
        f"database_uri = sqlite:///{root / 'auth.db'}\n"
        "admin_username = admin\n"
        f"admin_password = {ADMIN_PASSWORD}\n"
        "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
        "auth_cache_ttl_seconds = 60\n"  # one PBKDF2 check per minute, not per request
    )
    secret = {"MLFLOW_FLASK_SERVER_SECRET_KEY": secrets.token_hex(16)}  # its CSRF key
    server = MlflowServer(root, auth_config=ini, env=secret)
    try:
        server.start()
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("MLFLOW_TRACKING_USERNAME", "admin")
            mp.setenv("MLFLOW_TRACKING_PASSWORD", ADMIN_PASSWORD)
            get_app_client("basic-auth", tracking_uri=server.uri).create_user(USER, PASSWORD)
        yield server
    finally:
        server.kill()


@pytest.fixture(scope="module")
def sweep(team, tmp_path_factory):
    """``run.py -m seed=0,1,2,3`` against the server, as alice: (output, runs by seed, cwd)."""
    cwd = tmp_path_factory.mktemp("sweep")
    env = _env(MLFLOW_TRACKING_URI=team.uri, MLFLOW_TRACKING_USERNAME=USER, MLFLOW_TRACKING_PASSWORD=PASSWORD)
    seeds = "seed=" + ",".join(map(str, SEEDS))
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", seeds, *BUDGET, f"hydra.sweep.dir={cwd / 'multirun'}"],
        cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_USERNAME", USER)
        mp.setenv("MLFLOW_TRACKING_PASSWORD", PASSWORD)
        client = MlflowClient(team.uri)
        runs = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    return out.stdout, {int(r.data.params["seed"]): r for r in runs}, cwd


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The same run (seed 0) into a local sqlite store: what the server's runs must match."""
    launch = tmp_path_factory.mktemp("local")
    with pytest.MonkeyPatch.context() as mp:
        for key in [k for k in os.environ if k.startswith("MLFLOW_")]:
            mp.delenv(key)
        train(_cfg("seed=0", *BUDGET), run_dir=launch / "run", launch_dir=launch)
    client = MlflowClient(f"sqlite:///{launch / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    return client, run


@pytest.fixture
def as_alice(team, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", USER)
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", PASSWORD)
    return MlflowClient(team.uri)


def _artifacts(client: MlflowClient, run_id: str, path: str | None = None) -> set[str]:
    found = set()
    for a in client.list_artifacts(run_id, path):
        found |= _artifacts(client, run_id, a.path) if a.is_dir else {a.path}
    return found


def _histories(client: MlflowClient, run) -> dict[str, list[int]]:
    return {
        k: sorted(m.step for m in client.get_metric_history(run.info.run_id, k)) for k in run.data.metrics
    }


def test_the_sweep_lands_on_the_server_like_a_local_run(sweep, local, as_alice, team):
    _, runs, cwd = sweep
    local_client, local_run = local
    assert sorted(runs) == list(SEEDS)
    assert {r.info.status for r in runs.values()} == {"FINISHED"}
    for seed, run in runs.items():
        p = run.data.params
        assert (p["seed"], p["algo"], p["prior"], p["train.total_steps"], p["train.num_envs"]) == (
            str(seed), "lwh", "senavo", "2000", "4",
        )  # fmt: skip
        assert p["eval.episodes"] == "3" and p["eval.every"] == "2000"
        assert {k: v for k, v in p.items() if k != "seed"} == {
            k: v for k, v in local_run.data.params.items() if k != "seed"
        }
        # Every metric the loop logs, at the same steps as the local run. The episode
        # metrics come only once an episode has ended: for them seed 0 alone is compared.
        histories, expected = _histories(as_alice, run), _histories(local_client, local_run)
        if seed != 0:
            expected = {k: v for k, v in expected.items() if k not in EPISODE_METRICS or k in histories}
        assert histories == expected
        assert {"eval/success_rate", "loss/policy", "train/fps"} <= set(histories)
        assert all(histories.values())
        # The artifacts went through the server into its --artifacts-destination.
        assert run.info.artifact_uri.startswith("mlflow-artifacts:")
        assert _artifacts(as_alice, run.info.run_id) == _artifacts(local_client, local_run.info.run_id)
        assert "config.yaml" in _artifacts(as_alice, run.info.run_id)
        run_dir = Path(run.data.tags["run_dir"])
        config = as_alice.download_artifacts(run.info.run_id, "config.yaml", str(cwd / f"dl{seed}"))
        assert Path(config).read_text() == (run_dir / "config.yaml").read_text()
    assert list((team.root / "artifacts").rglob("last.pt"))
    assert not (cwd / "mlruns").exists() or not any((cwd / "mlruns").rglob("*.pt"))


def _status(uri: str, credentials: tuple[str, str] | None) -> int:
    request = urllib.request.Request(f"{uri}/api/2.0/mlflow/experiments/search?max_results=10")
    if credentials is not None:
        token = base64.b64encode(":".join(credentials).encode()).decode()
        request.add_header("Authorization", f"Basic {token}")
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status
    except urllib.error.HTTPError as err:
        return err.code


def test_requests_without_or_with_wrong_credentials_are_refused(team):
    assert _status(team.uri, None) == 401
    assert _status(team.uri, (USER, "not-" + PASSWORD)) == 401
    assert _status(team.uri, ("mallory", PASSWORD)) == 401
    assert _status(team.uri, (USER, PASSWORD)) == 200


def test_the_password_lands_in_no_run_log_or_console(sweep, team):
    output, runs, cwd = sweep
    for secret in (PASSWORD, ADMIN_PASSWORD):
        assert secret not in output
        for run in runs.values():
            assert not [k for k, v in {**run.data.params, **run.data.tags}.items() if secret in v]
        for path in cwd.rglob("*"):
            if path.is_file() and path.suffix in (".log", ".yaml", ".json", ".txt"):
                assert secret not in path.read_text(errors="replace"), path
    assert PASSWORD not in (team.root / "server.log").read_text()


def test_credentials_in_the_uri_are_refused_before_a_run_starts(team, as_alice, tmp_path):
    uri = team.uri.replace("http://", f"http://{USER}:{PASSWORD}@")
    for args in ([], ["-m", "seed=0,1"]):  # one run (a ConfigError), a sweep (its sweeper refuses)
        out = subprocess.run(
            [sys.executable, str(ROOT / "run.py"), *args, *BUDGET],
            cwd=tmp_path, env=_env(MLFLOW_TRACKING_URI=uri), capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert out.returncode != 0, out.stderr[-3000:]
        assert "MLFLOW_TRACKING_URI contains credentials" in out.stderr
        assert "MLFLOW_TRACKING_PASSWORD" in out.stderr
        assert PASSWORD not in out.stdout + out.stderr
    cfg = _cfg()
    cfg.tracking.tracking_uri = uri
    with pytest.raises(ConfigError, match=r"tracking\.tracking_uri contains credentials") as err:
        validate(cfg)
    assert PASSWORD not in str(err.value)
    with pytest.raises(ValueError, match="contains credentials"):
        MlflowTracker(uri, "lwh", tmp_path / "mlruns", "never", {})
    # No run named "never" in any experiment (the test does not count on the sweep's runs).
    experiments = [e.experiment_id for e in as_alice.search_experiments()]
    assert experiments and not as_alice.search_runs(experiments, "attributes.run_name = 'never'")


def test_the_credentials_file_works_and_wrong_credentials_are_named(team, tmp_path, monkeypatch):
    for key in [k for k in os.environ if k.startswith("MLFLOW_TRACKING_")]:
        monkeypatch.delenv(key)
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / ".mlflow").mkdir()
    creds = tmp_path / ".mlflow" / "credentials"
    creds.write_text(f"[mlflow]\nmlflow_tracking_username = {USER}\nmlflow_tracking_password = {PASSWORD}\n")
    tracker = MlflowTracker(team.uri, "lwh-file-creds", tmp_path / "mlruns", "from-file", {})
    tracker.log_metrics({"x": 1.0}, 0)
    tracker.close()
    creds.write_text(f"[mlflow]\nmlflow_tracking_username = {USER}\nmlflow_tracking_password = wrong\n")
    with pytest.raises(MlflowException, match=r"refused this run .*MLFLOW_TRACKING_USERNAME"):
        MlflowTracker(team.uri, "lwh-file-creds", tmp_path / "mlruns", "refused", {})
    creds.write_text(f"[mlflow]\nmlflow_tracking_username = {USER}\nmlflow_tracking_password = {PASSWORD}\n")
    client = MlflowClient(team.uri)
    (run,) = client.search_runs([client.get_experiment_by_name("lwh-file-creds").experiment_id])
    assert run.info.status == "FINISHED" and run.data.metrics == {"x": 1.0}
