"""lwh.tracking.uri.resolve_tracking_uri: the configured URI, else $MLFLOW_TRACKING_URI, else
./mlflow.db of the launch directory, credentials refused from wherever the URI came; the old
resolvers of the tracker, the analysis and experiments status are this one."""

from __future__ import annotations

from pathlib import Path

import pytest

from lwh.tracking.uri import CredentialsInUriError, resolve_tracking_uri

SECRET = "hunter2"


@pytest.fixture
def no_env(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


def test_the_configured_uri_wins(monkeypatch, tmp_path):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://env-host:5000")
    assert resolve_tracking_uri("http://team:5000", tmp_path) == "http://team:5000"


def test_else_the_environments(monkeypatch, tmp_path):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://env-host:5000")
    assert resolve_tracking_uri(None, tmp_path) == "http://env-host:5000"
    assert resolve_tracking_uri("", tmp_path) == "http://env-host:5000"


def test_else_mlflow_db_in_the_launch_directory_made_absolute(no_env, monkeypatch, tmp_path):
    (tmp_path / "launch").mkdir()
    monkeypatch.chdir(tmp_path)
    assert (
        resolve_tracking_uri(None, tmp_path / "launch") == f"sqlite:///{tmp_path.resolve()}/launch/mlflow.db"
    )
    assert resolve_tracking_uri(None, Path("launch")) == f"sqlite:///{tmp_path.resolve()}/launch/mlflow.db"


@pytest.mark.parametrize(
    "uri", [f"http://alice:{SECRET}@team:5000", f"https://{SECRET}@team", f"postgresql://u:{SECRET}@db/x"]
)
def test_credentials_in_the_configured_uri_are_refused_naming_the_setting(no_env, tmp_path, uri):
    with pytest.raises(CredentialsInUriError, match=r"^--tracking-uri contains credentials") as err:
        resolve_tracking_uri(uri, tmp_path, "--tracking-uri")
    assert SECRET not in str(err.value)
    with pytest.raises(CredentialsInUriError, match=r"^tracking.tracking_uri contains credentials"):
        resolve_tracking_uri(uri, tmp_path)


def test_credentials_in_the_environments_uri_are_refused_naming_the_variable(monkeypatch, tmp_path):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"http://alice:{SECRET}@team:5000")
    with pytest.raises(CredentialsInUriError, match=r"^MLFLOW_TRACKING_URI contains credentials") as err:
        resolve_tracking_uri(None, tmp_path, "--tracking-uri")
    assert SECRET not in str(err.value)
    # A configured URI is the one used: the environment's is not read.
    assert resolve_tracking_uri("http://team:5000", tmp_path) == "http://team:5000"


def test_the_analysis_default_is_the_resolvers(no_env, monkeypatch, tmp_path):
    import argparse

    from analysis.cli import _uri

    monkeypatch.chdir(tmp_path)
    expected = f"sqlite:///{tmp_path.resolve()}/mlflow.db"
    assert _uri(argparse.Namespace(tracking_uri=None)) == resolve_tracking_uri(None, tmp_path) == expected
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"http://alice:{SECRET}@team:5000")
    with pytest.raises(CredentialsInUriError, match=r"^MLFLOW_TRACKING_URI"):
        _uri(argparse.Namespace(tracking_uri=None))
    with pytest.raises(CredentialsInUriError, match=r"^--tracking-uri"):
        _uri(argparse.Namespace(tracking_uri=f"http://bob:{SECRET}@team:5000"))


def test_status_and_adopt_refuse_a_uri_with_credentials_before_reading(no_env, monkeypatch, tmp_path, capsys):
    from experiments.adopt import main as adopt
    from experiments.status import main as status

    monkeypatch.chdir(tmp_path)
    uri = f"http://alice:{SECRET}@team:5000"
    for main in (status, adopt):
        with pytest.raises(SystemExit, match=r"^error: --tracking-uri contains credentials") as err:
            main(["fig7", "--tracking-uri", uri])
        assert SECRET not in str(err.value)
    with pytest.raises(SystemExit, match=r"^error: tracking.tracking_uri contains credentials"):
        status(["fig7", f"tracking.tracking_uri={uri}"])
    assert not (tmp_path / "mlflow.db").exists()
