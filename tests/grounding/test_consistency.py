"""The domain's definitions applied to a grounded state (grounding.consistency), on hand-made states."""
import numpy as np
import pytest

from grounding.consistency import RULES, arrays, atoms_of, consistent
from planner import Atom

NAMES = ["a", "b", "c"]


def _state(**over):
    n = len(NAMES)
    pair = lambda v: np.where(np.eye(n, dtype=bool), np.nan, v)   # noqa: E731
    s = {"free": np.array(0.9), "holding": np.full(n, 0.05), "clear": np.full(n, 0.9), "ground": np.full(n, 0.9),
         "empty": np.full(n, 0.8), "on": pair(0.02), "in": pair(0.01), "above": pair(0.05),
         "left": pair(0.5), "right": pair(0.5), "front": pair(0.5), "behind": pair(0.5)}
    s.update(over)
    return s


def test_an_object_on_another_makes_it_unclear_above_and_not_on_the_ground():
    on = _state()["on"].copy()
    on[0, 1] = 0.95                                       # a on b
    s = consistent(_state(on=on))
    assert s["clear"][1] == pytest.approx(0.05)           # b is not clear
    assert s["clear"][0] == pytest.approx(0.9)            # a still is
    assert s["above"][0, 1] == pytest.approx(0.95)        # on implies above
    assert s["ground"][0] == pytest.approx(0.05)          # a is on b, not on the table
    assert s["left"][0, 1] == pytest.approx(0.05) and s["front"][1, 0] == pytest.approx(0.05)   # vertically related
    assert s["left"][0, 2] == pytest.approx(0.5)          # unrelated pairs untouched


def test_holding_makes_the_hand_not_free_and_only_one_object_held():
    holding = np.array([0.9, 0.6, 0.05])
    s = consistent(_state(holding=holding), rules=("free", "single", "clear"))
    assert float(s["free"]) == pytest.approx(0.5 * (0.9 + 0.1))
    assert s["holding"][0] == pytest.approx(0.9) and s["holding"][1] == pytest.approx(0.1)
    assert s["clear"][0] == pytest.approx(0.1)
    assert s["ground"][0] == pytest.approx(0.9)           # the ground rule was not asked for


def test_an_object_in_a_container_makes_it_not_empty():
    inside = _state()["in"].copy()
    inside[2, 0] = 0.97                                   # c in a
    s = consistent(_state(**{"in": inside}), rules=("empty",))
    assert s["empty"][0] == pytest.approx(0.03) and s["empty"][1] == pytest.approx(0.8)


def test_round_trip_and_unknown_rules():
    atoms = {Atom("free"): 0.7, Atom("clear", "a"): 0.2, Atom("on", "a", "b"): 0.9, Atom("on", "b", "a"): 0.1}
    s = arrays(atoms, ["a", "b"])
    assert np.isnan(s["on"][0, 0]) and atoms_of(s, atoms, ["a", "b"]) == atoms
    assert atoms_of(consistent(s, ()), atoms, ["a", "b"]) == atoms
    with pytest.raises(ValueError, match="unknown consistency rule"):
        consistent(s, ("nonsense",))
    assert set(RULES) >= {"clear", "above", "spatial"}
