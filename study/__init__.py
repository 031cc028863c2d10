"""Reproduction study of Tan et al. (ACC 2020): MAS attacks on PPO actions and adversarial training."""


def load_agent(run_id: str, results_dir=None):
    """Rebuild the trained policy of a training run from the tracking store."""
    from study.tracking import DEFAULT_RESULTS, load_agent as _load

    return _load(run_id, results_dir or DEFAULT_RESULTS)
