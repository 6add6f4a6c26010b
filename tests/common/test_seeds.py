"""common.seeds: the ranges are disjoint, each evaluation names fit, validation and test, and seeds
that mix ranges are refused."""
import pytest

from common.seeds import (BENCHMARK, CHAIN_RANGES, CLOSED_LOOP_TEST, RANGE_SIZE, RANGES, SPLITS, TRIAL_RANGES,
                          VALIDATION, SeedRangeError, one_range, range_of, split_of)


def test_the_ranges_are_disjoint_and_each_evaluation_has_its_three():
    starts = sorted(RANGES.values())
    assert all(b - a >= RANGE_SIZE for a, b in zip(starts, starts[1:]))
    for table in (CHAIN_RANGES, TRIAL_RANGES):
        assert tuple(table) == SPLITS and set(table.values()) <= set(starts)
    assert not set(CHAIN_RANGES.values()) & set(TRIAL_RANGES.values())
    assert CHAIN_RANGES["test"] == BENCHMARK and TRIAL_RANGES["test"] == CLOSED_LOOP_TEST   # the reported figures
    assert TRIAL_RANGES["validation"] == VALIDATION
    assert range_of(BENCHMARK + RANGE_SIZE - 1) == "benchmark" and range_of(12) is None


def test_seeds_of_one_range_pass_and_mixed_ones_are_refused():
    assert split_of(CHAIN_RANGES["fit"] + 7, CHAIN_RANGES) == "fit" and split_of(VALIDATION, CHAIN_RANGES) is None
    assert one_range([BENCHMARK, BENCHMARK + 10], CHAIN_RANGES) == "test"
    with pytest.raises(SeedRangeError, match="mix ranges: test .* validation"):
        one_range([BENCHMARK, CHAIN_RANGES["validation"]], CHAIN_RANGES, "episodes")
    with pytest.raises(SeedRangeError, match="none of the ranges"):
        one_range([VALIDATION], CHAIN_RANGES)
