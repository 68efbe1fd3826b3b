"""Shard workers start on the CPU whatever the parent uses (a GPU parent holds the card)."""

import concurrent.futures
import multiprocessing
import os

from train.data import shards


def _platforms() -> str | None:
    return os.environ.get("JAX_PLATFORMS")


def test_workers_see_cpu_platform_and_the_parent_is_restored(monkeypatch):
    monkeypatch.setenv("JAX_PLATFORMS", "cuda")
    context = multiprocessing.get_context("spawn")
    with shards._worker_environment(JAX_PLATFORMS="cpu"), \
            concurrent.futures.ProcessPoolExecutor(1, mp_context=context) as pool:
        assert pool.submit(_platforms).result() == "cpu"
    assert os.environ["JAX_PLATFORMS"] == "cuda"
    monkeypatch.delenv("JAX_PLATFORMS")
    with shards._worker_environment(JAX_PLATFORMS="cpu"):
        assert os.environ["JAX_PLATFORMS"] == "cpu"
    assert "JAX_PLATFORMS" not in os.environ
