"""Training configuration: frozen dataclasses, JSON round trips and CLI flags.

Every field of every config is a command-line flag named `--<section>.<field-name>` (for
example `--core.epochs 5`, `--model.hidden 32`, `--data.data-dir DIR`; see `envs.cli`);
the one-line comment beside each field is its `--help` text. Booleans are `--progress` /
`--no-progress`, tuples take space-separated values (`--tasks` also comma-separated).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Mapping, Sequence

from envs import cli
from envs.physics.backend import check_physics
from nerp_jax.models import ModelConfig
from train.buckets import DEFAULT_BUCKETS, check_buckets, default_buckets


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Where the datasets live and how big they are when generated."""

    data_dir: str = "data/default"  # root holding demos_{train,test}/ and collision_{train,test}/
    generate_if_missing: bool = True  # generate a missing dataset instead of failing
    train_problems: int = 7000  # problems in the generated demonstration train split (paper: 7000)
    test_problems: int = 500  # problems in the generated demonstration test (validation) split
    num_objects: int = 5  # objects per generated problem, the most with min_objects (paper: 5)
    min_objects: int = 0  # fewest objects per generated problem (0: all have num_objects)
    collision_train_pairs: int = 200000  # object pairs in the generated collision train split
    collision_test_pairs: int = 10000  # object pairs in the generated collision test split
    collision_query_problems: int = 100  # test problems whose planner-query pairs (train.data.problem_pairs) also validate u_xi (0: none)
    data_seed: int = 0  # seed of dataset generation (the test split has its own seed stream)
    physics: str = "auto"  # physics of demonstration generation: "auto" (MJX on a GPU/TPU, else C), "c" (C MuJoCo) or "mjx" (batched)
    workers: int = 1  # processes generating dataset shards in parallel


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Optimiser (paper: Adagrad, lr 0.01, no decay, initial accumulator 0, eps 1e-10)."""

    name: str = "adagrad"  # one of: adagrad, adam
    learning_rate: float = 0.01  # step size
    initial_accumulator_value: float = 0.0  # Adagrad's initial squared-gradient sum
    eps: float = 1e-10  # added to the denominator
    grad_clip_norm: float = 0.0  # clip the global gradient norm to this (0: no clipping)
    decay_steps: int = 0  # cosine-decay the step size over this many steps (0: constant)
    final_lr_fraction: float = 0.01  # step size after decay_steps, as a fraction of learning_rate


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Weights of the joint objective and the goal net's perturbed negatives."""

    select_weight: float = 1.0  # weight of the selection BCE (h_Phi)
    select_target: str = "options"  # selection BCE labels: "options" (every object the
    # expert could equally have moved) or "moved" (only the one it moved: the paper's labels)
    delta_weight: float = 1.0  # weight of the delta L2 error norm (pi_Omega), metres
    goal_weight: float = 1.0  # weight of the goal-satisfaction BCE (r_Psi)
    goal_tolerance: float = 0.005  # a move within this distance of the goal reaches it (m)
    num_perturbed: int = 4  # perturbed negatives per goal move (label 0)
    perturb_min: float = 0.01  # smallest perturbation of a true goal delta (m, > tolerance)
    perturb_max: float = 0.15  # largest perturbation of a true goal delta (m)
    collision_threshold: float = 0.5  # sigmoid(u_xi) above this means "collides" in metrics
    collision_near_band: float = 0.005  # |signed distance| (m) of the near-contact pairs in metrics


@dataclasses.dataclass(frozen=True)
class TrainLoopConfig:
    """Schedule of one training task (the core nets or the collision net)."""

    epochs: int = 50  # passes over the training split
    batch_size: int = 256  # global batch (split over all devices; must divide evenly)
    log_every: int = 50  # steps per jitted chunk: one progress/metrics record per chunk
    checkpoint_every: int = 200  # steps between periodic checkpoints (rounded up to a chunk)
    eval_batch_size: int = 1024  # samples per vmapped validation batch
    max_to_keep: int = 2  # periodic checkpoints kept besides the best one
    buckets: cli.Ints = ()  # core task: slot counts of its object-count buckets (train.buckets), each <= model.max_objects (empty: every sample padded to the data's N)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: both tasks, their data, optimiser and output directory."""

    run_dir: str = "runs/default"  # checkpoints, config.json, metrics.jsonl, curves.png go here
    seed: int = 0  # seed of initialisation, data order, dropout and perturbations
    progress: bool = True  # show a progress bar
    tasks: cli.Names = ("core", "collision")  # which tasks to train, in this order
    export_dtype: str = "bfloat16"  # dtype of the exported model's stored arrays (float32 or bfloat16)
    init_model: str = ""  # exported model whose nets stand in for tasks never trained in run_dir ("": random init)
    finetune: bool = False  # the trained tasks also start from init_model's nets (fine-tuning) instead of a random init
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)  # network sizes
    data: DataConfig = dataclasses.field(default_factory=DataConfig)  # datasets
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)  # optimiser of both tasks
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)  # objective
    core: TrainLoopConfig = dataclasses.field(
        default_factory=lambda: TrainLoopConfig(buckets=DEFAULT_BUCKETS)
    )  # f_Theta, h_Phi, pi_Omega, r_Psi (the default buckets are fitted to model.max_objects)
    collision: TrainLoopConfig = dataclasses.field(
        default_factory=lambda: TrainLoopConfig(epochs=10, batch_size=64, eval_batch_size=128)
    )  # u_xi

    def __post_init__(self):
        if self.core.buckets == DEFAULT_BUCKETS:  # the default, fitted to the model's size
            object.__setattr__(self, "core", dataclasses.replace(
                self.core, buckets=default_buckets(self.model.max_objects)))
        validate(self)


TASKS = ("core", "collision")
# Fields that may change between a run and its resumption (they do not alter the result).
RESUMABLE_FIELDS = frozenset(
    {"run_dir", "progress", "tasks", "core.epochs", "collision.epochs",
     "core.log_every", "collision.log_every", "core.checkpoint_every",
     "collision.checkpoint_every", "core.max_to_keep", "collision.max_to_keep",
     "core.eval_batch_size", "collision.eval_batch_size", "data.generate_if_missing",
     "data.physics", "data.workers",
     "data.collision_query_problems", "export_dtype", "init_model"}
)


def validate(config: TrainConfig) -> TrainConfig:
    """Raises ValueError naming the first bad field of `config`; returns it unchanged."""
    if config.finetune and not config.init_model:
        raise ValueError("finetune starts from init_model's nets: give --init-model")
    for name in ("core", "collision"):
        loop = getattr(config, name)
        for field in ("epochs", "batch_size", "log_every", "checkpoint_every",
                      "eval_batch_size", "max_to_keep"):
            if getattr(loop, field) < 1:
                raise ValueError(f"{name}.{field} must be >= 1, got {getattr(loop, field)}")
    if config.core.buckets:
        try:
            check_buckets(config.core.buckets, config.model.max_objects)
        except ValueError as err:
            raise ValueError(f"core.buckets: {err}") from None
    if config.collision.buckets:
        raise ValueError("collision.buckets must be empty: the collision task has fixed shapes")
    bad = [t for t in config.tasks if t not in TASKS]
    if bad or not config.tasks:
        raise ValueError(f"tasks must be a non-empty subset of {TASKS}, got {config.tasks}")
    if config.export_dtype not in ("float32", "bfloat16"):
        raise ValueError(f"export_dtype must be 'float32' or 'bfloat16', got {config.export_dtype!r}")
    if config.data.collision_query_problems < 0:
        raise ValueError(f"data.collision_query_problems must be >= 0, got "
                         f"{config.data.collision_query_problems}")
    check_physics(config.data.physics, "data.physics")
    if config.optim.name not in ("adagrad", "adam"):
        raise ValueError(f"optim.name must be 'adagrad' or 'adam', got {config.optim.name!r}")
    if config.optim.learning_rate <= 0:
        raise ValueError(f"optim.learning_rate must be > 0, got {config.optim.learning_rate}")
    if config.optim.decay_steps < 0 or not 0 <= config.optim.final_lr_fraction <= 1:
        raise ValueError("need optim.decay_steps >= 0 and 0 <= optim.final_lr_fraction <= 1, "
                         f"got {config.optim.decay_steps}, {config.optim.final_lr_fraction}")
    loss = config.loss
    if not 0 < loss.goal_tolerance < loss.perturb_min <= loss.perturb_max:
        raise ValueError(
            "need 0 < loss.goal_tolerance < loss.perturb_min <= loss.perturb_max, got "
            f"{loss.goal_tolerance}, {loss.perturb_min}, {loss.perturb_max}"
        )
    if loss.num_perturbed < 0:
        raise ValueError(f"loss.num_perturbed must be >= 0, got {loss.num_perturbed}")
    if loss.select_target not in ("options", "moved"):
        raise ValueError(f"loss.select_target must be 'options' or 'moved', got "
                         f"{loss.select_target!r}")
    if loss.collision_near_band <= 0:
        raise ValueError(f"loss.collision_near_band must be > 0, got {loss.collision_near_band}")
    if not 0 < loss.collision_threshold < 1:
        raise ValueError(f"loss.collision_threshold must be in (0, 1), got {loss.collision_threshold}")
    if min(loss.select_weight, loss.delta_weight, loss.goal_weight) < 0:
        raise ValueError("loss weights must be >= 0")
    return config


# ----------------------------------------------------------------------------- JSON


def to_dict(config: Any) -> dict:
    """Nested plain-Python dict of a (nested) config dataclass."""
    return dataclasses.asdict(config)


def from_dict(cls: type, values: Mapping[str, Any]) -> Any:
    """Builds `cls` from a nested dict as written by `to_dict`.

    Raises ValueError on keys `cls` does not have. Missing keys take their defaults.
    """
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(f"{cls.__name__} has no fields {unknown}")
    defaults = cls()
    kwargs = {}
    for name, value in values.items():
        default = getattr(defaults, name)
        if dataclasses.is_dataclass(default):
            kwargs[name] = from_dict(type(default), value)
        elif isinstance(default, tuple):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def flatten(config: Any, prefix: str = "") -> dict[str, Any]:
    """{"section.field": value} for every leaf field of a nested config."""
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out.update(flatten(value, f"{prefix}{f.name}."))
        else:
            out[prefix + f.name] = value
    return out


def differences(a: Any, b: Any, ignore: frozenset = frozenset()) -> list[str]:
    """Human-readable list of leaf fields that differ between configs a and b."""
    fa, fb = flatten(a), flatten(b)
    return [f"{k}: {fa.get(k)!r} != {fb.get(k)!r}" for k in sorted(set(fa) | set(fb))
            if k not in ignore and fa.get(k) != fb.get(k)]


def save_json(path, config: Any) -> None:
    """Writes `config` as indented JSON."""
    with open(path, "w") as f:
        json.dump(to_dict(config), f, indent=2, sort_keys=True)
        f.write("\n")


def load_json(path, cls: type = TrainConfig) -> Any:
    """Reads a config written by `save_json`."""
    with open(path) as f:
        return from_dict(cls, json.load(f))


# ----------------------------------------------------------------------------- CLI

PROG = "python -m train.main"


def parse_args(argv: Sequence[str] | None = None) -> TrainConfig:
    """TrainConfig from command-line flags (`envs.cli`: `--section.field-name VALUE`);
    exits with status 2 on unknown, malformed or invalid (`validate`) flags."""
    return cli.parse(TrainConfig, argv, prog=PROG, description=(
        "Train NeRP (f_Theta, h_Phi, pi_Omega, r_Psi jointly; u_xi separately)."))
