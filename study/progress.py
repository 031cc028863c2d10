"""The progress bar of a training job: episodes done, the recent mean return, environment steps per second."""

from __future__ import annotations

import sys
import time

import numpy as np

RECENT = 100  # episodes in the "recent mean return" of progress bars and receipts


class Progress:
    """A tqdm bar over episodes showing the recent mean return and environment steps per second."""

    def __init__(self, total: int | None, name: str, enabled: bool):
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
