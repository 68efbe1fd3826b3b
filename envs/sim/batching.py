"""Padded batch sizes for the simulator's jitted calls, so each compiles for few shapes."""

import numpy as np


def bucket_size(k: int) -> int:
    """Padded size of a batch of k >= 1 items: a power of two, at least 4."""
    return max(4, 1 << (k - 1).bit_length())


def padded_rows(k: int, at_least: int = 1) -> np.ndarray:
    """int[bucket_size(max(k, at_least))]: row indices 0..k-1, the last one repeated as
    padding (`at_least` keeps calls of varying k on one compiled shape)."""
    return np.minimum(np.arange(bucket_size(max(k, at_least))), k - 1)
