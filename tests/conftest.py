import pytest


@pytest.fixture(autouse=True)
def _isolated_tracking(monkeypatch):
    """Tests choose their own store; a user's MLFLOW_TRACKING_URI must not leak in."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("STUDY_RESULTS_DIR", raising=False)
