"""eval.bench.bench_train: its flags' checks and the table it renders (nothing timed)."""

from __future__ import annotations

import pytest

from eval.bench import bench_train


def test_device_flag_is_checked_against_the_batch():
    assert bench_train.TrainBench(devices=2, batch_size=16).devices == 2
    with pytest.raises(ValueError, match="--devices 0 must be at least 1"):
        bench_train.TrainBench(devices=0)
    with pytest.raises(ValueError, match="--batch-size 15 does not split evenly over --devices 2"):
        bench_train.TrainBench(devices=2, batch_size=15)


def _raw(names):
    steps = {"12": {name: {"first_s": 1.0, "step_s": 4.0 / (i + 1)}
                    for i, name in enumerate(names)}}
    epoch = {name: {"epoch_s": 20.0 / (i + 1), "steps": 10 + i, "samples": 160,
                    "samples_per_s": 8.0 * (i + 1)} for i, name in enumerate(names)}
    return {"steps": steps, "epoch": epoch}


def test_one_device_keeps_the_three_columns():
    paths = bench_train.timed_paths(1)
    assert bench_train._columns(paths) == ["row", "padded, segment max", "buckets, face max",
                                           "speedup"]
    rows = bench_train._rows(_raw([p.name for p in paths]), paths)
    assert rows == [["step, N = 12 (s)", "4.000", "2.000", "2.0x"],
                    ["epoch of 160 mixture samples (s)", "20.0 (10 steps)", "10.0 (11 steps)",
                     "2.0x"],
                    ["samples/s", "8.0", "16.0", "2.0x"]]


def test_more_devices_add_a_column_and_its_speedup_over_the_padded_path():
    paths = bench_train.timed_paths(2)
    assert [p.devices for p in paths] == [1, 1, 2]
    assert bench_train._columns(paths) == [
        "row", "padded, segment max", "buckets, face max", "buckets, face max, 2 devices",
        "speedup, 1 device", "speedup, 2 devices"]
    rows = bench_train._rows(_raw([p.name for p in paths]), paths)
    assert rows[0] == ["step, N = 12 (s)", "4.000", "2.000", "1.333", "2.0x", "3.0x"]
    assert rows[2] == ["samples/s", "8.0", "16.0", "24.0", "2.0x", "3.0x"]
