"""Credentials never go in a tracking URI, checked in process and with no server: a run is
refused before it starts, and the password lands in no message. The same against a real
basic-auth server, through ``run.py``, is in test_tracking_server.py (``e2e``)."""

from __future__ import annotations

import pytest
from budget import TINY
from train_helpers import make_cfg

from lwh.config import ConfigError, validate
from lwh.tracking.mlflow_tracker import MlflowTracker
from lwh.train import train

PASSWORD = "pw-not-to-be-seen"
#: Port 9 (discard): nothing is ever sent there, the URI is refused first.
URI = f"http://alice:{PASSWORD}@127.0.0.1:9"


def test_credentials_in_mlflow_tracking_uri_refuse_the_run_before_it_starts(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", URI)
    with pytest.raises(ConfigError, match="MLFLOW_TRACKING_URI contains credentials") as err:
        train(make_cfg(*TINY), run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert "MLFLOW_TRACKING_PASSWORD" in str(err.value) and PASSWORD not in str(err.value)
    assert not (tmp_path / "run").exists() and not list(tmp_path.iterdir())


def test_credentials_in_the_config_or_the_tracker_are_refused(tmp_path):
    cfg = make_cfg()
    cfg.tracking.tracking_uri = URI
    with pytest.raises(ConfigError, match=r"tracking\.tracking_uri contains credentials") as err:
        validate(cfg)
    assert PASSWORD not in str(err.value)
    with pytest.raises(ValueError, match="contains credentials") as err:
        MlflowTracker(URI, "lwh", tmp_path / "mlruns", "never", {})
    assert PASSWORD not in str(err.value)
