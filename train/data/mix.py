"""Suite mixtures of a demonstration dataset (`DemoConfig.mix`): parsing and per-problem draws."""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from envs.world import suites


@dataclasses.dataclass(frozen=True)
class MixEntry:
    """One suite of a demonstration mixture: problems of `low..high` objects (uniform),
    drawn with probability proportional to `weight`."""

    suite: str  # a name of envs.world.suites.SUITES
    low: int  # fewest objects
    high: int  # most objects
    weight: float  # relative share of problems (> 0)


# Named mixtures for `DemoConfig.mix`. "suites": every suite of envs.world.suites with
# procedural shapes (the real objects are held out to test generalisation), the packed
# and small tables weighted up because they separate planners. Crowds stop at 12
# objects, the networks' default padding (ModelConfig.max_objects): f_Theta's triples grow
# as N^3, so 16 slots would make every training sample cost about 2.5x the 12-slot one.
MIXTURES = {
    "suites": "paper:4-8:3,small:2-3:2,dense:5-10:3,crowd:10-12:1,lookalike:4-8:1",
}

_MIX_ENTRY = re.compile(r"^([a-z_]+):(\d+)(?:-(\d+))?:([^:,]+)$")


def parse_mix(text: str) -> tuple[MixEntry, ...]:
    """Parses "SUITE:LOW-HIGH:WEIGHT,..." (or "SUITE:N:WEIGHT", or a name of MIXTURES).

    Raises ValueError naming the entry for an unknown suite, an object count outside the
    suite's range, a malformed entry or weights that are negative, not finite or do not
    sum to a positive number.
    """
    spec = MIXTURES.get(text, text)
    entries = []
    for part in (p.strip() for p in spec.split(",")):
        match = _MIX_ENTRY.match(part)
        if not match:
            raise ValueError(f"mix entry {part!r} is not SUITE:LOW-HIGH:WEIGHT (named "
                             f"mixtures: {', '.join(MIXTURES)})")
        name, low, high, weight = match.groups()
        low, high = int(low), int(high or low)
        try:
            suite = suites.get_suite(name)
            for n in (low, high):
                suite.check_objects(n)
        except ValueError as err:
            raise ValueError(f"mix entry {part!r}: {err}") from None
        if low > high:
            raise ValueError(f"mix entry {part!r}: {low} objects is more than {high}")
        try:
            weight = float(weight)
        except ValueError:
            weight = float("nan")
        if not np.isfinite(weight) or weight < 0:
            raise ValueError(f"mix entry {part!r}: weight must be finite and >= 0")
        entries.append(MixEntry(name, low, high, weight))
    if sum(e.weight for e in entries) <= 0:
        raise ValueError(f"mix {text!r}: the weights must sum to a positive number")
    return tuple(entries)


def draw_from_mix(mixture: tuple[MixEntry, ...], seed: int, index: int) -> tuple[str, int]:
    """(suite, objects) of problem `index`, drawn from the mixture with a generator
    seeded by (seed, index) alone, so any problem (and shard) can be redrawn."""
    rng = np.random.default_rng([seed, index, 0x313])
    weights = np.array([e.weight for e in mixture])
    entry = mixture[int(rng.choice(len(mixture), p=weights / weights.sum()))]
    return entry.suite, int(rng.integers(entry.low, entry.high + 1))


def objects_in_problem(index: int, low: int, high: int) -> int:
    """Objects in problem `index` of a dataset of low..high objects in turn."""
    return low + index % (high - low + 1)
