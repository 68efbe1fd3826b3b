"""Progress accounting of closed-loop runs, in plan steps.

An episode is worth its step budget (2K or K+1 plan steps): each plan call moves the bar
by one step of it, and a finished episode adds what its budget had left.
"""

from __future__ import annotations

import numpy as np

from eval.loop.episode import EpisodeBatch


def counted(batch: EpisodeBatch) -> np.ndarray:
    """int[M] plan steps each episode of `batch` has earned: its plan calls, at most its
    budget, and the whole budget once it is over."""
    return np.where(batch.active, np.minimum(batch.plan_calls, batch.allotted), batch.allotted)


class Progress:
    """Moves a tqdm-like bar (anything with `update(n)`; None: no bar) by the plan steps
    episodes earn between two batches."""

    def __init__(self, bar, batch: EpisodeBatch):
        self.bar = bar  # the bar, or None
        self.seen = np.zeros(len(batch.active), np.int64)  # int[M] steps already shown
        self.update(batch)

    def update(self, batch: EpisodeBatch) -> None:
        """Shows what each episode earned since the last update, problem by problem."""
        now = counted(batch)
        if self.bar is not None:
            for step in (now - self.seen)[now > self.seen]:
                self.bar.update(int(step))
        self.seen = now
