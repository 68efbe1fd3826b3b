"""Padded batch sizes of the simulator's jitted calls."""

import numpy as np

from envs.sim.batching import bucket_size, padded_rows


def test_bucket_sizes_are_powers_of_two_covering_the_batch():
    for k in range(1, 300):
        size = bucket_size(k)
        assert size >= max(k, 4) and size & (size - 1) == 0
        assert size == 4 or size < 2 * k  # the smallest such power of two
    assert len({bucket_size(k) for k in range(1, 1025)}) == 9  # 4, 8, ..., 1024


def test_padded_rows_repeat_the_last_row():
    np.testing.assert_array_equal(padded_rows(1), [0, 0, 0, 0])
    np.testing.assert_array_equal(padded_rows(5), [0, 1, 2, 3, 4, 4, 4, 4])
    np.testing.assert_array_equal(padded_rows(8), np.arange(8))
