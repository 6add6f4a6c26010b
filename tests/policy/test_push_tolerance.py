"""benchmarks/push_tolerance.py: the expert's slide-on shifted off its push line."""
import numpy as np


def test_corner_angle_is_zero_on_a_diagonal_and_45_on_a_face(load_script):
    tol = load_script("push_tolerance")
    assert abs(tol.corner_angle(np.radians(45.0), 0.0)) < 1e-9
    assert abs(tol.corner_angle(0.0, np.radians(90.0)) - 45.0) < 1e-9
    assert abs(tol.corner_angle(np.radians(100.0), np.radians(10.0)) - 45.0) < 1e-9   # a quarter turn is the same square
    assert abs(tol.corner_angle(np.radians(30.0), 0.0) - 15.0) < 1e-9


def test_the_expert_slides_on_its_line_and_misses_the_block_far_off_it(load_script):
    tol = load_script("push_tolerance")
    on = tol.run_trial((0, 6_000_000, 0.0, 0.0, 0.0))
    off = tol.run_trial((0, 6_000_000, 0.08, 0.0, 0.0))        # the fist passes 8 cm beside the block
    assert on["seed"] == off["seed"] and 0.0 <= on["corner"] <= 45.0
    assert on["success"] is True and off["success"] is False


def test_the_table_counts_successes_per_offset_and_corner(load_script):
    tol = load_script("push_tolerance")
    trials = [{"trial": 0, "seed": 1, "success": True, "corner": 5.0},
              {"trial": 1, "seed": 2, "success": False, "corner": 30.0},
              {"trial": 2, "seed": None, "success": None, "corner": None}]
    text = tol.markdown([{"across": 1.0, "along": 0.0, "end": 0.0, "trials": trials}], "cmd", 3, 6_000_000)
    assert "| 1 | 0 | 0 | 1/2 | 1/1 | 0/1 |" in text and "Regenerate: `cmd`" in text
