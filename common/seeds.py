"""The one table of seed ranges. Every random choice of an episode follows from its seed, so a range
used to choose something (validation) must never be the range that reports it (test).

| range | first seed | used by |
|---|---|---|
| dataset | SHA-256 of (base, split, task, index, attempt), 60 bits | `sim.generate.episode_seed` (demonstrations, DAgger, fit split) |
| benchmark | 2,000,000 + episode | `integration.benchmark`: chained plans, reported |
| closed-loop test | 3,000,000 + trial | `policy.evaluate`'s default: per-action success, reported |
| validation | 5,000,000 + trial | choices of the policy, executor and monitor (`benchmarks/monitor_errors.py`, `policy.evaluate --seed-base`) |
| tolerance | 6,000,000 + trial | `experiments/push_tolerance.py` (the expert's keypoints shifted) |
| unit tests | 7,000,000 + i | tests that need fresh scenes |

A retry of a trial whose expert prefix failed adds `RETRY_STRIDE` per attempt, so a range holds at
most `RETRY_STRIDE` trials.
"""
from __future__ import annotations

BENCHMARK = 2_000_000
CLOSED_LOOP_TEST = 3_000_000
VALIDATION = 5_000_000
TOLERANCE = 6_000_000
UNIT_TESTS = 7_000_000
RETRY_STRIDE = 100_000

RANGES = {"benchmark": BENCHMARK, "closed_loop_test": CLOSED_LOOP_TEST, "validation": VALIDATION,
          "tolerance": TOLERANCE, "unit_tests": UNIT_TESTS}


def trial_seed(base: int, trial: int, attempt: int = 0) -> int:
    """Seed of a trial's `attempt`-th try (0: the first) in the range starting at `base`."""
    return base + trial + RETRY_STRIDE * attempt


def range_of(seed: int) -> str | None:
    """The name of the range `seed` lies in (None: outside every numbered range, e.g. a dataset seed)."""
    for name, start in RANGES.items():
        if start <= seed < start + RETRY_STRIDE * 10:
            return name
    return None
