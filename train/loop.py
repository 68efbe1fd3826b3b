"""Training loop of NeRP: jitted chunks of steps, validation, checkpoints, logs, curves.

Both tasks (the core nets, and u_xi separately) run through `fit`. The training split
lives on every device; a jitted chunk runs up to `log_every` optimiser steps in a
`lax.fori_loop`, gathering each batch on device from the epoch's permutation
`jax.random.permutation(fold_in(data_key, epoch), num_train)` and splitting it over the
"data" mesh axis. Step s of a run is batch `s % steps_per_epoch` of epoch
`s // steps_per_epoch` (the remainder of the permutation is dropped) and draws its
randomness (dropout, perturbed negatives, point subsets) from `fold_in(step_key, s)`, so a
run resumed from the checkpoint of step s repeats exactly what an uninterrupted run does.
A task with object-count buckets (`Task.buckets`, the core nets by default) instead
splits its data into buckets of a few slot counts (`train.buckets`) and runs one jitted
step per batch of the epoch's schedule, a function of (seed, epoch): every sample once,
each bucket's batches of its own shape; validation pools every bucket.
Checkpoints are written every `checkpoint_every` steps (at chunk ends) and after every
epoch; each epoch ends with validation, and the best epoch by `Task.best_metric` is kept.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from tqdm import tqdm

from train.checkpoint import TrainCheckpointer
from train.logs import CURVES_FILE, METRICS_FILE, MetricsLog, plot_curves  # noqa: F401
from nerp_jax.models import CollisionNet, ModelConfig, NeRPCore
from train import buckets as buckets_lib
from train import losses, sharding
from train.config import LossConfig, OptimConfig, TrainLoopConfig

_DATA_STREAM, _STEP_STREAM, _EVAL_STREAM = 1, 2, 3  # fold_in tags of the run seed


@struct.dataclass
class TrainState:
    """What a checkpoint holds: optimiser steps done, parameters, optimiser state."""

    step: jnp.ndarray  # int32[]
    params: Any
    opt_state: Any


@dataclasses.dataclass(frozen=True)
class Task:
    """One training objective with its validation."""

    name: str  # "core" or "collision": subdirectory of the run and log label
    loss_fn: Callable  # (params, batch, key) -> (loss f32[], dict of f32[] terms)
    eval_fn: Callable  # (params, validation data on device) -> dict of host metrics
    best_metric: str  # validation metric that selects the best checkpoint
    minimize: bool  # True when a smaller best_metric is better
    buckets: tuple | None = None  # a demo task's object-count buckets (None: fixed shapes)


@dataclasses.dataclass(frozen=True)
class FitResult:
    """Outcome of `fit`."""

    state: TrainState  # final state (replicated)
    best_params: Any  # parameters of the best validation epoch (final ones if none)
    best_step: int | None  # step of the best epoch
    best_metrics: dict | None  # its validation metrics
    steps_per_epoch: int  # optimiser steps per epoch
    epoch_seconds: list  # wall time of each epoch trained in this call (s)
    bucket_counts: dict | None = None  # {"train"|"val": {"<slots>": samples}} of a bucketed task


def make_optimizer(config: OptimConfig) -> optax.GradientTransformation:
    """The configured optimiser (default: the paper's Adagrad at a constant step size)."""
    lr = config.learning_rate
    if config.decay_steps > 0:
        lr = optax.cosine_decay_schedule(lr, config.decay_steps, config.final_lr_fraction)
    if config.name == "adagrad":
        tx = optax.adagrad(lr,
                           initial_accumulator_value=config.initial_accumulator_value,
                           eps=config.eps)
    elif config.name == "adam":
        tx = optax.adam(lr, eps=config.eps)
    else:
        raise ValueError(f"unknown optimiser {config.name!r}")
    if config.grad_clip_norm > 0:
        tx = optax.chain(optax.clip_by_global_norm(config.grad_clip_norm), tx)
    return tx


def map_batches(fn: Callable, data: Mapping[str, jnp.ndarray], batch_size: int) -> Any:
    """Inside jit: fn(batch_index, batch) over consecutive batches of `data` (lax.map).

    The last batch is padded by repeating the final sample; outputs are cut back to the
    number of samples, so results do not depend on `batch_size`.
    """
    count = jax.tree_util.tree_leaves(data)[0].shape[0]
    num_batches = -(-count // batch_size)
    pad = num_batches * batch_size - count

    def split(x):
        x = jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1), mode="edge")
        return x.reshape((num_batches, batch_size) + x.shape[1:])

    batches = jax.tree_util.tree_map(split, data)
    out = jax.lax.map(lambda args: fn(*args), (jnp.arange(num_batches), batches))
    return jax.tree_util.tree_map(
        lambda y: y.reshape((num_batches * batch_size,) + y.shape[2:])[:count], out)


@functools.lru_cache(maxsize=8)
def core_task(model_config: ModelConfig, loss_config: LossConfig, eval_batch_size: int,
              seed: int, buckets: tuple | None = None, aggregation: str = "faces") -> Task:
    """f_Theta, h_Phi, pi_Omega, r_Psi trained jointly; best epoch by validation loss.

    buckets: object-count buckets (None: every sample keeps the data's N slots);
    aggregation: f_Theta's max (`nerp_jax.kgnn`). Its eval_fn takes one split's arrays
    or the parts of a bucketed split, and pools them.
    """
    model = NeRPCore(model_config, aggregation=aggregation)
    eval_key = jax.random.fold_in(jax.random.key(seed), _EVAL_STREAM)

    @jax.jit
    def terms(params, data):
        def one(index, batch):
            key = jax.random.fold_in(eval_key, index)
            return losses.core_terms(model, params, batch, key, loss_config, True)
        return map_batches(one, {k: data[k] for k in losses.DEMO_KEYS}, eval_batch_size)

    def eval_fn(params, data):
        parts = data if isinstance(data, (list, tuple)) else [data]
        host = [sharding.to_host(terms(params, part)) for part in parts]
        pooled = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *host)
        goal = np.concatenate([sharding.to_host(part["goal_reached"]) for part in parts])
        return losses.core_metrics(pooled, goal, loss_config)

    return Task("core", lambda p, b, k: losses.core_loss(model, p, b, k, loss_config),
                eval_fn, best_metric="val_loss", minimize=True,
                buckets=None if buckets is None else tuple(buckets))


@functools.lru_cache(maxsize=8)
def collision_task(model_config: ModelConfig, loss_config: LossConfig,
                   eval_batch_size: int) -> Task:
    """u_xi trained with BCE; validated deterministically (FPS subsets); best by val loss."""
    model = CollisionNet(model_config)

    @jax.jit
    def logits(params, data):
        one = lambda index, batch: losses.collision_logits(model, params, batch, None)
        return map_batches(one, {k: data[k] for k in losses.COLLISION_KEYS}, eval_batch_size)

    def eval_fn(params, data):
        distance = data.get("distance")
        return losses.collision_metrics(
            sharding.to_host(logits(params, data)), sharding.to_host(data["collides"]),
            loss_config, None if distance is None else sharding.to_host(distance))

    return Task("collision",
                lambda p, b, k: losses.collision_loss(model, p, b, k, loss_config),
                eval_fn, best_metric="val_loss", minimize=True)


@functools.lru_cache(maxsize=8)
def make_chunk_fn(task: Task, optim: OptimConfig, batch_size: int, num_train: int,
                  seed: int, mesh) -> Callable:
    """Jitted (state, data, epoch, start, num_steps) -> (state, summed terms).

    Runs `num_steps` optimiser steps on batches start .. start + num_steps - 1 of
    `epoch`; the summed terms include "nonfinite", the number of non-finite losses.
    """
    root = jax.random.key(seed)
    data_key = jax.random.fold_in(root, _DATA_STREAM)
    step_key = jax.random.fold_in(root, _STEP_STREAM)
    grad_fn = jax.value_and_grad(task.loss_fn, has_aux=True)
    optimizer = make_optimizer(optim)

    def chunk(state: TrainState, data, epoch, start, num_steps):
        order = jax.random.permutation(jax.random.fold_in(data_key, epoch), num_train)

        def step(i, carry):
            state, sums = carry
            index = jax.lax.dynamic_slice_in_dim(order, (start + i) * batch_size, batch_size)
            batch = jax.tree_util.tree_map(lambda x: jnp.take(x, index, axis=0), data)
            batch = sharding.constrain_batch(batch, mesh)
            key = jax.random.fold_in(step_key, state.step)
            (loss, terms), grads = grad_fn(state.params, batch, key)
            updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
            params = optax.apply_updates(state.params, updates)
            terms = dict(terms, nonfinite=(~jnp.isfinite(loss)).astype(jnp.float32))
            sums = jax.tree_util.tree_map(jnp.add, sums, terms)
            return TrainState(state.step + 1, params, opt_state), sums

        example = jax.tree_util.tree_map(lambda x: x[:batch_size], data)
        shapes = jax.eval_shape(task.loss_fn, state.params, example, step_key)[1]
        zeros = {k: jnp.zeros((), jnp.float32) for k in list(shapes) + ["nonfinite"]}
        return jax.lax.fori_loop(0, num_steps, step, (state, zeros))

    donate = (0,) if jax.default_backend() != "cpu" else ()
    return jax.jit(chunk, donate_argnums=donate,
                   out_shardings=sharding.replicated(mesh))


@functools.lru_cache(maxsize=8)
def make_bucket_step_fn(task: Task, optim: OptimConfig, seed: int, mesh) -> Callable:
    """Jitted (state, part, index, weight) -> (state, terms): one optimiser step on
    samples `index` int32[B] of one bucket's arrays `part`, weighted by weight f32[B]
    (0: a filler), with randomness from fold_in(step key, state.step). Compiled once per
    bucket shape; terms include "nonfinite"."""
    step_key = jax.random.fold_in(jax.random.key(seed), _STEP_STREAM)
    grad_fn = jax.value_and_grad(task.loss_fn, has_aux=True)
    optimizer = make_optimizer(optim)

    def step(state: TrainState, part, index, weight):
        batch = jax.tree_util.tree_map(lambda x: jnp.take(x, index, axis=0), part)
        batch = sharding.constrain_batch(dict(batch, weight=weight), mesh)
        key = jax.random.fold_in(step_key, state.step)
        (loss, terms), grads = grad_fn(state.params, batch, key)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        terms = dict(terms, nonfinite=(~jnp.isfinite(loss)).astype(jnp.float32))
        return TrainState(state.step + 1, params, opt_state), terms

    donate = (0,) if jax.default_backend() != "cpu" else ()
    return jax.jit(step, donate_argnums=donate, out_shardings=sharding.replicated(mesh))


def fixed_runner(task, optim, loop, seed, mesh, train_data):
    """(steps per epoch, run(state, epoch, start, count) -> (state, summed terms))."""
    num_train = jax.tree_util.tree_leaves(train_data)[0].shape[0]
    steps_per_epoch = num_train // loop.batch_size
    if steps_per_epoch == 0:
        raise ValueError(f"{task.name}: batch size {loop.batch_size} exceeds the "
                         f"{num_train} training samples")
    chunk_fn = make_chunk_fn(task, optim, loop.batch_size, num_train, seed, mesh)
    train_dev = sharding.put_replicated(dict(train_data), mesh)
    return steps_per_epoch, lambda state, epoch, start, count: chunk_fn(
        state, train_dev, epoch, start, count)


def bucket_runner(task, optim, loop, seed, mesh, train: buckets_lib.BucketedData):
    """`fixed_runner` of a bucketed task: a jitted step per batch of the epoch's schedule
    (`train.buckets.epoch_schedule`), randomness from fold_in(step key, step)."""
    step_fn = make_bucket_step_fn(task, optim, seed, mesh)
    parts = [sharding.put_replicated(part, mesh) for part in train.parts]

    def run(state, epoch, start, count):
        part, index, weight = buckets_lib.epoch_schedule(seed, _DATA_STREAM, epoch,
                                                         train.sizes, loop.batch_size)
        sums = None
        for t in range(start, start + count):
            state, terms = step_fn(state, parts[part[t]], index[t], weight[t])
            sums = terms if sums is None else jax.tree_util.tree_map(jnp.add, sums, terms)
        return state, sums

    return buckets_lib.steps_per_epoch(train.sizes, loop.batch_size), run


def _bucketed(task: Task, data: Mapping[str, np.ndarray], model_config: ModelConfig):
    """`data` split into `task.buckets` (host), restricted to the demonstration arrays."""
    return buckets_lib.split_buckets({k: data[k] for k in losses.DEMO_KEYS}, task.buckets,
                                     model_config.max_objects)


# ----------------------------------------------------------------------------- fit


def _better(metrics: Mapping, best: tuple | None, task: Task) -> bool:
    value = metrics.get(task.best_metric)
    if best is None:
        return True
    if value is None or not math.isfinite(value):
        return False
    old = best[1].get(task.best_metric)
    if old is None or not math.isfinite(old):
        return True
    return value < old if task.minimize else value > old


def fit(task: Task, params: Any, train_data: Mapping[str, np.ndarray],
        val_data: Mapping[str, np.ndarray], *, loop: TrainLoopConfig, optim: OptimConfig,
        seed: int, directory, model_config: ModelConfig, mesh=None,
        progress: bool = False, on_chunk: Callable[[int], None] | None = None,
        extra_val: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> FitResult:
    """Trains `params` on `task`, resuming from `directory`'s latest checkpoint if any.

    Args:
      params: initial variables (used when there is no checkpoint; a template otherwise).
      train_data, val_data: dicts of host arrays with a common leading sample axis.
      directory: task directory (checkpoints, metrics.jsonl, curves.png).
      mesh: 1-D "data" mesh (default: all devices).
      on_chunk: called with the step count after each chunk is logged, before any
        checkpoint of that step is written (monitoring; tests kill the process there).
      extra_val: {name: arrays} further validation sets, reported as `{name}_{metric}`
        beside val_data's metrics; the best checkpoint is still chosen on val_data.
    """
    mesh = sharding.data_mesh() if mesh is None else mesh
    sharding.check_batch_size(loop.batch_size, mesh)
    bucket_counts = None
    if task.buckets is None:
        steps_per_epoch, run_chunk = fixed_runner(task, optim, loop, seed, mesh, train_data)
        val_parts = dict(val_data)
        extra_parts = {name: dict(arrays) for name, arrays in (extra_val or {}).items()}
    else:
        train_buckets = _bucketed(task, train_data, model_config)
        val_buckets = _bucketed(task, val_data, model_config)
        steps_per_epoch, run_chunk = bucket_runner(task, optim, loop, seed, mesh,
                                                    train_buckets)
        val_parts = val_buckets.parts
        extra_parts = {name: _bucketed(task, arrays, model_config).parts
                       for name, arrays in (extra_val or {}).items()}
        bucket_counts = {"train": train_buckets.counts(), "val": val_buckets.counts()}
    total = loop.epochs * steps_per_epoch
    directory = Path(directory)
    optimizer = make_optimizer(optim)
    state = TrainState(step=jnp.zeros((), jnp.int32), params=params,
                       opt_state=optimizer.init(params))
    state = sharding.put_replicated(sharding.to_host(state), mesh)
    checkpointer = TrainCheckpointer(directory, model_config, loop.max_to_keep)
    if checkpointer.latest_step() is not None:
        state = checkpointer.restore(state)
    step = int(sharding.to_host(state.step))
    log = MetricsLog(directory / METRICS_FILE)
    log.truncate_after(step)
    # A best checkpoint newer than `step` comes from a run killed between saving it and
    # the periodic checkpoint of the same epoch end; the resumed run recomputes that
    # epoch bit for bit, finds it no better, and keeps it.
    best = checkpointer.best()
    if bucket_counts is not None:
        log.append({"kind": "buckets", "step": step, "batch_size": loop.batch_size,
                    "steps_per_epoch": steps_per_epoch, **bucket_counts})
    val_dev = sharding.put_replicated(val_parts, mesh)
    extra_dev = {name: sharding.put_replicated(parts, mesh)
                 for name, parts in extra_parts.items()}
    bar = tqdm(total=total, initial=step, desc=task.name, unit="step", disable=not progress)
    epoch_seconds, epoch_start, last_saved = [], time.perf_counter(), step
    while step < total:
        epoch, start = divmod(step, steps_per_epoch)
        count = min(loop.log_every, steps_per_epoch - start)
        began = time.perf_counter()
        state, sums = run_chunk(state, epoch, start, count)
        sums = sharding.to_host(sums)
        if sums.pop("nonfinite") > 0:
            raise FloatingPointError(f"{task.name}: non-finite loss within steps "
                                     f"{step}..{step + count - 1}; lower the learning rate")
        step += count
        seconds = time.perf_counter() - began
        terms = {k: float(v) / count for k, v in sums.items()}
        log.append({"kind": "train", "step": step, "epoch": epoch, "seconds": seconds,
                    **terms})
        bar.update(count)
        bar.set_postfix(loss=f"{terms['loss']:.4f}")
        if on_chunk is not None:
            on_chunk(step)
        epoch_done = step % steps_per_epoch == 0
        if epoch_done:
            epoch_seconds.append(time.perf_counter() - epoch_start)
            metrics = task.eval_fn(state.params, val_dev)
            for name, arrays in extra_dev.items():
                metrics |= {f"{name}_{k}": v for k, v in task.eval_fn(state.params,
                                                                      arrays).items()}
            log.append({"kind": "val", "step": step, "epoch": epoch + 1,
                        "epoch_seconds": epoch_seconds[-1], **metrics})
            if _better(metrics, best, task):
                checkpointer.save_best(step, state.params, metrics)
                best = (step, metrics)
            if log.enabled:
                plot_curves(log.records(), directory / CURVES_FILE, task.name)
            epoch_start = time.perf_counter()
        if epoch_done or step // loop.checkpoint_every > last_saved // loop.checkpoint_every:
            checkpointer.save(step, state)
            last_saved = step
    bar.close()
    best_params = checkpointer.restore_best(state.params) if best else state.params
    checkpointer.close()
    return FitResult(state=state, best_params=best_params,
                     best_step=best[0] if best else None,
                     best_metrics=best[1] if best else None,
                     steps_per_epoch=steps_per_epoch, epoch_seconds=epoch_seconds,
                     bucket_counts=bucket_counts)
