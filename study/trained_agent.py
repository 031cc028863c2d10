"""A trained agent read back from its training run in the store: its config, weights and Adam's state.

Weights load with `torch.load(weights_only=True)`: tensors only, no code unpickled.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from study.config import RunConfig, from_dict
from study.tracking import DEFAULT_RESULTS, StoreError, client, get_run


def load_training_config(run_id: str, results_dir: Path = DEFAULT_RESULTS) -> RunConfig:
    """The config a training run recorded (its config.json)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = client(results_dir).download_artifacts(run_id, "config.json", tmp)
        return from_dict(RunConfig, json.loads(Path(path).read_text()))


def load_agent(run_id: str, results_dir: Path = DEFAULT_RESULTS, snapshot: str = "final"):
    """Rebuild the trained policy of a training run from the store (no unpickling of code).

    snapshot: 'final' (model/weights.pt) or 'best' (model/best.pt, the selection's best snapshot)."""
    import torch

    from study.agent import ActorCritic

    get_run(run_id, results_dir)
    config = load_training_config(run_id, results_dir)
    agent = ActorCritic.from_config(config)
    artifact = "model/best.pt" if snapshot == "best" else "model/weights.pt"
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = client(results_dir).download_artifacts(run_id, artifact, tmp)
        except Exception as error:
            raise StoreError(f"run {run_id} has no {artifact}"
                             + (" (it was trained without --select-every)" if snapshot == "best" else "")) from error
        agent.load_state_dict(torch.load(path, weights_only=True))
    agent.eval()
    return agent


def load_optimizer_state(run_id: str, results_dir: Path = DEFAULT_RESULTS) -> dict | None:
    """Adam's state saved with a training run (model/optimizer.pt), or None if it has none."""
    import torch

    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = client(results_dir).download_artifacts(run_id, "model/optimizer.pt", tmp)
        except Exception:
            return None
        return torch.load(path, weights_only=True)
