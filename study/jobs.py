"""Jobs: a training or evaluation computation wrapped in its MLflow run and its receipt.

The receipt is each job's last act, written atomically after the run is FINISHED; make uses it
as the job's target, so a job killed half way leaves no receipt and is redone.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from study import tracking
from study.config import RunConfig, config_hash

RECENT = 100  # episodes in the "recent mean return" of progress bars and receipts


class Progress:
    """A tqdm bar over episodes showing the recent mean return and environment steps per second."""

    def __init__(self, total: int, name: str, enabled: bool):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=name, unit="ep", file=sys.stderr, disable=not enabled,
                        mininterval=1.0, dynamic_ncols=True)
        self.returns: list[float] = []
        self.start = time.perf_counter()

    def update(self, returns: list[float], env_steps: int) -> None:
        self.returns.extend(returns)
        seconds = max(time.perf_counter() - self.start, 1e-9)
        if self.returns:
            self.bar.set_postfix(ret=f"{np.mean(self.returns[-RECENT:]):.1f}", sps=f"{env_steps / seconds:,.0f}",
                                 refresh=False)
        self.bar.update(len(returns))

    def close(self) -> None:
        self.bar.close()


def episodes_frame(episodes) -> pd.DataFrame:
    frame = pd.DataFrame([vars(e) for e in episodes]).rename(columns={"index": "episode", "env_return": "return"})
    frame["return_scaled"] = frame["return"] / 100.0
    return frame.dropna(axis=1, how="all")


def log_table(run: tracking.TrackedRun, frame: pd.DataFrame, name: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        frame.to_parquet(path, index=False)
        run.log_file(path)


def train_job(config: RunConfig, results_dir: Path, progress: bool = True) -> dict:
    """Train one agent inside a tracked run; return (and write) its receipt."""
    from study.train import train

    experiment_id = tracking.ensure_experiment(config.profile, results_dir)
    store = tracking.client(results_dir)
    with tracking.TrackedRun(store, experiment_id, config.run_name, tracking.training_tags(config)) as run:
        tracking.log_config(run, config)
        bar = Progress(config.episodes, config.run_name, progress)

        def on_episodes(new, env_steps):
            run.log_metrics(
                [{"episode_return": e.env_return, "episode_return_scaled": e.env_return / 100.0,
                  "episode_length": e.length, "attack_delta_norm": e.attack_delta_norm,
                  "attack_iterations": e.attack_iterations} for e in new],
                [e.index for e in new],
            )
            bar.update([e.env_return for e in new], env_steps)

        result = train(config, on_episodes)
        bar.close()
        final_mean = float(np.mean([e.env_return for e in result.episodes[-RECENT:]]))
        run.log_metrics([{"final_mean_return": final_mean, "env_steps": result.env_steps,
                          "train_seconds": result.seconds,
                          "steps_per_second": result.env_steps / result.seconds}], [len(result.episodes)])
        log_table(run, episodes_frame(result.episodes), "episodes.parquet")
        tracking.save_weights(run, result.agent.state_dict())

    receipt = {
        "run_id": run.run_id, "run_name": config.run_name, "stage": "train", "profile": config.profile,
        "agent": config.agent, "seed": config.seed, "git_commit": tracking.git_commit(),
        "config_hash": config_hash(config), "episodes": len(result.episodes), "env_steps": result.env_steps,
        "seconds": round(result.seconds, 1), "final_mean_return": round(final_mean, 3),
    }
    tracking.write_json_atomic(tracking.receipt_path(results_dir, config.profile, "train", config.run_name),
                               receipt)
    print(f"{config.run_name}: {len(result.episodes)} episodes, {result.env_steps:,} steps in "
          f"{result.seconds:.0f} s ({result.env_steps / result.seconds:,.0f} steps/s), "
          f"last-{RECENT} mean return {final_mean:.1f}, run {run.run_id}", flush=True)
    return receipt
