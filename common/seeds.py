"""The one table of seed ranges. Every random choice of an episode follows from its seed, so a range
used to choose something (fit, validation) must never be the range that reports it (test).

| range | first seed | used by |
|---|---|---|
| dataset | SHA-256 of (base, split, task, index, attempt), 60 bits | `sim.generate.episode_seed` (demonstrations, DAgger, fit split) |
| chain test | 2,000,000 + episode | `integration.benchmark --range test`: chained plans, reported |
| trial test | 3,000,000 + trial | `policy.evaluate --range test`: per-action success, reported |
| trial fit | 4,000,000 + trial | `policy.evaluate --range fit`: anything fitted to trials |
| trial validation | 5,000,000 + trial | `policy.evaluate`'s default: choices of the policy, executor and monitor (`benchmarks/monitor_errors.py`) |
| tolerance | 6,000,000 + trial | `experiments/push_tolerance.py` (the expert's keypoints shifted) |
| unit tests | 7,000,000 + i | tests that need fresh scenes |
| chain fit | 8,000,000 + episode | `integration.benchmark --range fit`: anything fitted to episodes (thresholds) |
| chain validation | 9,000,000 + episode | `integration.benchmark`'s default: every choice |

Each range holds `RANGE_SIZE` seeds. A random composition's seed (`sim.tasks.random_composition`)
counts as an episode seed: `--tasks random:N` in a range draws compositions base + 0 .. base + N - 1.
A retry of a trial whose expert prefix failed adds `RETRY_STRIDE` per attempt, so a range holds at
most `RETRY_STRIDE` trials. `CHAIN_RANGES` and `TRIAL_RANGES` name the three ranges (fit,
validation, test) of each evaluation; `one_range` refuses seeds that mix them.
"""
from __future__ import annotations

from typing import Iterable, Mapping

BENCHMARK = 2_000_000          # the chained-plan benchmark's test range
CLOSED_LOOP_TEST = 3_000_000
TRIAL_FIT = 4_000_000
VALIDATION = 5_000_000         # policy.evaluate's validation range
TOLERANCE = 6_000_000
UNIT_TESTS = 7_000_000
CHAIN_FIT = 8_000_000
CHAIN_VALIDATION = 9_000_000
RANGE_SIZE = 1_000_000
RETRY_STRIDE = 100_000

RANGES = {"benchmark": BENCHMARK, "closed_loop_test": CLOSED_LOOP_TEST, "trial_fit": TRIAL_FIT,
          "validation": VALIDATION, "tolerance": TOLERANCE, "unit_tests": UNIT_TESTS, "chain_fit": CHAIN_FIT,
          "chain_validation": CHAIN_VALIDATION}

SPLITS = ("fit", "validation", "test")
DEFAULT_SPLIT = "validation"
"""What `--range` means when not given: choices are made on validation; test must be asked for."""
CHAIN_RANGES = {"fit": CHAIN_FIT, "validation": CHAIN_VALIDATION, "test": BENCHMARK}
"""`integration.benchmark`'s ranges: split -> first seed."""
TRIAL_RANGES = {"fit": TRIAL_FIT, "validation": VALIDATION, "test": CLOSED_LOOP_TEST}
"""`policy.evaluate`'s ranges: split -> first seed."""


class SeedRangeError(ValueError):
    """Seeds outside the ranges asked for, or from more than one (the message says which)."""


def trial_seed(base: int, trial: int, attempt: int = 0) -> int:
    """Seed of a trial's `attempt`-th try (0: the first) in the range starting at `base`."""
    return base + trial + RETRY_STRIDE * attempt


def range_of(seed: int) -> str | None:
    """The name of the range `seed` lies in (None: outside every numbered range, e.g. a dataset seed)."""
    for name, start in RANGES.items():
        if start <= seed < start + RANGE_SIZE:
            return name
    return None


def split_of(seed: int, ranges: Mapping[str, int]) -> str | None:
    """Which of `ranges` (split -> first seed) holds `seed` (None: none of them)."""
    for split, start in ranges.items():
        if start <= seed < start + RANGE_SIZE:
            return split
    return None


def one_range(seeds: Iterable[int], ranges: Mapping[str, int], what: str = "seeds") -> str:
    """The split of `ranges` that holds every one of `seeds`; SeedRangeError when one lies in none
    or they lie in two (`what` names them in the message)."""
    found: dict[str, int] = {}
    for seed in seeds:
        split = split_of(seed, ranges)
        if split is None:
            raise SeedRangeError(f"{what}: seed {seed:,} lies in none of the ranges "
                                 + ", ".join(f"{s} {b:,}+" for s, b in ranges.items()))
        found.setdefault(split, seed)
    if len(found) > 1:
        raise SeedRangeError(f"{what} mix ranges: " + ", ".join(f"{s} (seed {x:,})" for s, x in found.items()))
    if not found:
        raise SeedRangeError(f"{what}: no seed")
    return next(iter(found))
