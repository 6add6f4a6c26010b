"""The domain's definitions applied to a grounded state (grounding.consistency), on hand-made states."""
import numpy as np
import pytest

from grounding.consistency import DEFAULT_RULES, RULES, arrays, atoms_of, consistent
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
    s = consistent(_state(on=on), rules=("clear", "ground", "above", "spatial"))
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
    from grounding.consistency import parse_rules
    assert parse_rules("none") == () and parse_rules("all") == RULES and parse_rules("default") == DEFAULT_RULES and parse_rules("on+clear") == ("on", "clear")
    with pytest.raises(ValueError, match="fly"):
        parse_rules("on+fly")


def test_on_is_capped_by_what_it_implies():
    on = _state()["on"].copy()
    on[0, 1] = on[2, 1] = 0.7                              # a on b? c on b?
    above = _state()["above"].copy()
    above[0, 1] = 0.9
    ground = np.array([0.1, 0.9, 0.95])                    # c is surely on the table
    s = consistent(_state(on=on, above=above, ground=ground, clear=np.array([0.9, 0.2, 0.9])), rules=("on",))
    assert s["on"][0, 1] == pytest.approx(0.7)             # nothing against it
    assert s["on"][2, 1] == pytest.approx(0.05)            # c is on the ground and not above b
    assert np.isnan(s["on"][0, 0])


def test_the_simulators_true_states_satisfy_every_rule(tiny_demos, tmp_path):
    """The rules are the simulator's own definitions: applied to true states (probabilities 0/1 of a
    generated dataset's atoms) they change nothing; applied to a perturbed one they move it back."""
    from grounding.consistency import on_scores
    from grounding.train.cache import CacheConfig, FrameCache, build
    cache = FrameCache(build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=16), progress=False))
    rows = [(m, cache.state(m).astype(float)) for m in range(len(cache))]
    s = {"p": np.concatenate([y for _, y in rows]), "obs": np.concatenate([np.full(len(y), m) for m, y in rows])}
    assert np.array_equal(on_scores(s, cache, RULES), s["p"])
    e = cache.episodes[0]
    clear = [i for i, a in enumerate(e["atoms"]) if a.startswith("(clear ")]
    holding = [i for i, a in enumerate(e["atoms"]) if a.startswith("(holding ")]
    p = s["p"].copy()
    p[holding[0]] = 0.95                                   # believe the first object held in observation 0
    out = on_scores({**s, "p": p}, cache, ("clear",))
    name = e["atoms"][holding[0]].split()[1].rstrip(")")
    k = next(i for i in clear if e["atoms"][i] == f"(clear {name})")
    assert s["p"][k] == 1.0 and out[k] == pytest.approx(0.05)      # a held object is not clear



def test_geometry_reads_the_horizontal_relations_off_the_located_positions():
    """left = the viewer's left (-y for the default viewer at +x), front = nearer the viewer (+x),
    a 3 cm dead band; right/behind are the converses; a vertical relation still excludes them."""
    at = np.array([[0.5, -0.10, 0.05], [0.5, 0.0, 0.05], [0.7, 0.01, 0.05]])
    s = consistent(_state(), ("geometry",), positions=at)
    assert s["left"][0, 1] > 0.99 and s["right"][1, 0] > 0.99 and s["right"][0, 1] < 0.01
    assert s["left"][1, 2] < 0.1 and s["right"][1, 2] < 0.1           # 1 cm apart: neither
    assert s["front"][2, 0] > 0.99 and s["behind"][0, 2] > 0.99 and s["front"][0, 1] < 0.1
    assert np.isnan(s["left"][0, 0])
    assert consistent(_state(), ("geometry",))["left"][0, 1] == 0.5     # no positions: nothing read
    pair = lambda v: np.where(np.eye(3, dtype=bool), np.nan, v)         # noqa: E731
    above = pair(0.05)
    above[0, 1] = 0.95
    s = consistent(_state(above=above), ("geometry", "spatial"), positions=at)
    assert s["left"][0, 1] <= 0.05 + 1e-12                               # a is above b: not beside it


def test_geometry_on_true_positions_keeps_the_true_horizontal_relations(tiny_demos, tmp_path):
    """Read off the objects' true positions, the rule decides left/right/front/behind as the simulator does."""
    from grounding.consistency import on_scores
    from grounding.train.cache import CacheConfig, FrameCache, build
    cache = FrameCache(build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=16), progress=False))
    rows = [(m, cache.state(m).astype(float)) for m in range(len(cache))]
    s = {"p": np.concatenate([y for _, y in rows]), "obs": np.concatenate([np.full(len(y), m) for m, y in rows]),
         "located": np.asarray(cache.array("poses")[:, :, :3, 3], float)}
    out = on_scores(s, cache, RULES)
    horizontal = np.concatenate([[a.split()[0].strip("(") in ("left", "right", "front", "behind")
                                  for a in cache.episodes[cache.episode_of(m)]["atoms"]] for m, _ in rows])
    assert horizontal.any() and not np.array_equal(out[horizontal], s["p"][horizontal])   # soft, not copied
    assert np.array_equal(out >= 0.5, s["p"] >= 0.5)


def test_over_caps_above_where_neither_centre_lies_over_the_other_part():
    """above needs one object over the other's footprint (grown by the simulator's 1 cm): read off the
    refined centres and their parts' extents, for pairs whose both extents are known; on restores above."""
    from grounding.consistency import over
    at = np.array([[0.5, 0.0, 0.10], [0.6, 0.0, 0.02], [0.51, 0.0, 0.02]])
    box = lambda c, h: [[c[0] - h, c[1] - h], [c[0] + h, c[1] + h]]       # noqa: E731
    extents = np.array([box(at[0], 0.025), box(at[1], 0.025), [[np.nan] * 2] * 2])
    o = over(at, extents)
    assert o[0, 1] < 1e-6 and o[2, 0] > 0.999 and (o[:, 2] == 1.0).all()
    pair = lambda v: np.where(np.eye(3, dtype=bool), np.nan, v)           # noqa: E731
    above = pair(0.9)
    s = consistent(_state(above=above), ("over",), positions=at, extents=extents)
    assert s["above"][0, 1] < 1e-6 and s["above"][1, 0] < 1e-6          # 10 cm apart: neither over the other
    assert s["above"][0, 2] == 0.9 and s["above"][2, 0] == 0.9          # the extent of 2 is unknown
    assert consistent(_state(above=above), ("over",), positions=at)["above"][0, 1] == 0.9   # no extents
    on = pair(0.0)
    on[0, 1] = 0.8
    s = consistent(_state(above=above, on=on), ("over", "above"), positions=at, extents=extents)
    assert s["above"][0, 1] == 0.8                                       # on implies above, after the cap


def test_over_on_true_boxes_keeps_every_true_above(tiny_demos, tmp_path):
    """With the objects' true centres and (axis-aligned) box extents, the cap leaves every true above atom true."""
    from grounding.consistency import on_scores
    from grounding.train.cache import CacheConfig, FrameCache, build
    cache = FrameCache(build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=16), progress=False))
    rows = [(m, cache.state(m).astype(float)) for m in range(len(cache))]
    poses, half = np.asarray(cache.array("poses"), float), np.asarray(cache.array("half_extents"), float)
    reach = np.abs(poses[:, :, :2, :3]) @ half[..., None]                  # the rotated box's x, y half reach
    centre = poses[:, :, :2, 3]
    s = {"p": np.concatenate([y for _, y in rows]), "obs": np.concatenate([np.full(len(y), m) for m, y in rows]),
         "located": poses[:, :, :3, 3], "extents": np.stack([centre - reach[..., 0], centre + reach[..., 0]], 2)}
    out = on_scores(s, cache, ("over",))
    above = np.concatenate([[a.startswith("(above ") for a in cache.episodes[cache.episode_of(m)]["atoms"]]
                            for m, _ in rows])
    assert (s["p"][above] > 0.5).any()                                   # the lifted block over the marker
    assert np.array_equal(out >= 0.5, s["p"] >= 0.5)
