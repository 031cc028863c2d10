"""Reproduction study of Tan et al. (ACC 2020): MAS attacks on PPO actions and adversarial training."""

import os

# MLflow 3 sends usage telemetry from every process that uses it unless told not to. The study
# talks to its own store only; MLFLOW_DISABLE_TELEMETRY=false in the environment allows it.
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")


def load_agent(run_id: str, results_dir=None):
    """Rebuild the trained policy of a training run from the tracking store."""
    from study.trained_agent import load_agent as _load
    from study.tracking import DEFAULT_RESULTS

    return _load(run_id, results_dir or DEFAULT_RESULTS)
