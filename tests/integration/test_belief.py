"""integration.belief: predict through effects, fuse readings, offer only consistent states, exactly."""
import itertools

import numpy as np
import pytest

from integration.belief import Belief, BeliefModel, consistent
from planner import Action, Atom

OBJECTS = {"block1": "block", "block2": "block", "cup1": "cup", "cup2": "cup", "bowl1": "bowl", "drawer1": "drawer"}


def reading(belief: Belief, true: set[Atom], p: float = 0.97, flip: set[Atom] = frozenset()) -> dict[Atom, float]:
    """A confident reading of the state `true`, wrong on `flip`."""
    return {a: (p if (a in true) != (a in flip) else 1 - p) for a in belief.atoms}


def start_state() -> set[Atom]:
    """block1 on block2, block2 and both cups on the table, cup1 full, the drawer closed, left/right
    and front/behind as converse pairs, the hand free."""
    s = {Atom("free"), Atom("on", "block1", "block2"), Atom("above", "block1", "block2"), Atom("ground", "block2"),
         Atom("ground", "cup1"), Atom("ground", "cup2"), Atom("empty", "cup2"), Atom("empty", "bowl1"),
         Atom("empty", "drawer1")}
    s |= {Atom("clear", x) for x in OBJECTS if x != "block2"}
    names = sorted(OBJECTS)
    for i, x in enumerate(names):
        for y in names[i + 1:]:
            s |= {Atom("left", x, y), Atom("right", y, x)}
    return s


def test_a_confident_reading_of_a_consistent_state_is_offered_back_first():
    b = Belief(OBJECTS)
    true = start_state()
    assert consistent(true, OBJECTS) == []
    b.update(reading(b, true))
    assert b.states(1)[0].atoms == frozenset(true)


@pytest.mark.parametrize("seed", range(4))
def test_every_state_offered_keeps_the_structure_and_scores_its_atoms(seed):
    b = Belief(OBJECTS)
    rng = np.random.default_rng(seed)
    b.update({a: float(rng.random()) for a in b.atoms})
    states = b.states(6)
    assert len(states) == 6 and all(s.log_prob >= t.log_prob for s, t in zip(states, states[1:]))
    for s in states:
        assert consistent(s.atoms, OBJECTS) == []
        direct = sum(np.log(b.probability(a)) if a in s.atoms else np.log1p(-b.probability(a)) for a in b.atoms)
        assert s.log_prob == pytest.approx(direct, abs=1e-6)
    assert len({s.atoms for s in states}) == 6


def test_the_best_state_beats_every_support_assignment_found_by_brute_force():
    objects = {"block1": "block", "block2": "block", "bowl1": "bowl", "tap1": "tap"}
    b = Belief(objects)
    rng = np.random.default_rng(7)
    b.update({a: float(rng.uniform(0.05, 0.95)) for a in b.atoms})
    best = b.states(1)[0]
    L = {a: (np.log(b.probability(a)), np.log1p(-b.probability(a))) for a in b.atoms}
    options = [b.options[x] for x in b.movable] + [[Atom("holding", "tap1"), None]]
    top = -np.inf
    for choice in itertools.product(*options):
        chosen = {c for c in choice if c is not None}
        held = [c.args[0] for c in chosen if c.name == "holding"]
        if len(held) > 1:
            continue
        fixed = set(chosen) | ({Atom("free")} if not held else set())
        fixed |= {Atom("clear", y) for y in objects
                  if y not in held and not any(Atom("on", x, y) in chosen for x in objects)}
        fixed |= {Atom("above", *c.args) for c in chosen if c.name == "on"}
        decided = set(b.forced_false) | {a for opts in options for a in opts if a is not None}
        decided |= {Atom("free")} | {Atom("clear", y) for y in objects} | {Atom("above", *c.args) for c in chosen if c.name == "on"}
        emptied = {Atom("empty", c.args[1]) for c in chosen if c.name == "in"}
        score = 0.0
        for a in b.atoms:
            if a in decided or a in emptied:
                score += L[a][0] if a in fixed else L[a][1]
            elif a.name in ("right", "behind"):
                continue
            elif a.name in ("left", "front"):
                conv = Atom({"left": "right", "front": "behind"}[a.name], a.args[1], a.args[0])
                score += max(L[a][0] + L[conv][0], L[a][1] + L[conv][1])
            else:
                score += max(L[a])
        top = max(top, score)
    assert best.log_prob == pytest.approx(top, abs=1e-6)


def test_predict_moves_the_effects_by_the_actions_reliability():
    model = BeliefModel(effects_done={"pick-from": 0.9}, effects_failed={"pick-from": 0.2})
    b = Belief(OBJECTS, model)
    b.update(reading(b, start_state()))
    before = b.probability(Atom("holding", "block1"))
    log = b.predict(Action("pick-from", "block1", "block2"), completed=True)
    assert b.probability(Atom("holding", "block1")) == pytest.approx(0.9 + 0.1 * before)
    assert b.probability(Atom("on", "block1", "block2")) == pytest.approx(0.1 * 0.97, rel=1e-3)
    assert "(holding block1)" in log["changed"] and log["reliability"] == 0.9
    state = b.states(1)[0].atoms
    assert Atom("holding", "block1") in state and Atom("free") not in state and Atom("clear", "block2") in state
    b2 = Belief(OBJECTS, model)
    b2.update(reading(b2, start_state()))
    b2.predict(Action("pick-from", "block1", "block2"), completed=False)
    assert Atom("on", "block1", "block2") in b2.states(1)[0].atoms          # a reported failure mostly changes nothing


def test_an_unseen_atom_keeps_its_prediction_through_three_actions():
    # the side cameras cannot see into a cup: a fitted weight of 0 for (empty cup) readings
    model = BeliefModel(weights={"scene/empty:cup": 0.0}, effects_done={"pour": 0.99})
    b = Belief(OBJECTS, model)
    true = start_state() - {Atom("ground", "cup1"), Atom("clear", "cup1"), Atom("free")} | {Atom("holding", "cup1")}
    b.update(reading(b, true))
    b.predict(Action("pour", "cup1", "cup2"), completed=True)
    true = true - {Atom("empty", "cup2")} | {Atom("empty", "cup1")}
    wrong = {Atom("empty", "cup1"), Atom("empty", "cup2")}        # every reading guesses the contents wrong
    b.update(reading(b, true, flip=wrong))
    for action, change in [(Action("place", "cup1"), ({Atom("ground", "cup1"), Atom("clear", "cup1"), Atom("free")},
                                                       {Atom("holding", "cup1")})),
                           (Action("pick-from", "block1", "block2"), ({Atom("holding", "block1"), Atom("clear", "block2")},
                                                                      {Atom("on", "block1", "block2"), Atom("free"),
                                                                       Atom("clear", "block1")})),
                           (Action("put-in", "block1", "bowl1"), ({Atom("in", "block1", "bowl1"), Atom("free"),
                                                                   Atom("clear", "block1")},
                                                                  {Atom("holding", "block1"), Atom("empty", "bowl1")}))]:
        b.predict(action, completed=True)
        true = (true - change[1]) | change[0]
        b.update(reading(b, true, flip=wrong))
        assert b.probability(Atom("empty", "cup1")) > 0.95 and b.probability(Atom("empty", "cup2")) < 0.05
    state = b.states(1)[0].atoms
    assert Atom("in", "block1", "bowl1") in state and consistent(state, OBJECTS) == []


def test_what_is_in_a_closed_drawer_keeps_its_belief():
    b = Belief(OBJECTS)
    true = start_state() - {Atom("on", "block1", "block2"), Atom("above", "block1", "block2"), Atom("empty", "drawer1")}
    true = true | {Atom("in", "block1", "drawer1"), Atom("clear", "block2")}
    b.update(reading(b, true))
    # a reading that no longer sees block1 anywhere: it stays in the shut drawer
    b.update(reading(b, true, flip={Atom("in", "block1", "drawer1"), Atom("ground", "block1")}))
    assert b.probability(Atom("in", "block1", "drawer1")) > 0.9
    assert Atom("in", "block1", "drawer1") in b.states(1)[0].atoms


def test_an_object_the_cameras_did_not_find_keeps_its_atoms_but_the_first_reading_counts():
    b = Belief(OBJECTS)
    true = start_state()
    moved = true - {Atom("on", "block1", "block2"), Atom("above", "block1", "block2")} | {Atom("ground", "block1"),
                                                                                         Atom("clear", "block2")}
    b.update(reading(b, moved), unseen={"block1"})                 # a first reading: nothing to keep, it counts
    assert b.probability(Atom("ground", "block1")) > 0.9
    b.update(reading(b, true), unseen={"block1"})                  # later: block1 was not found, its atoms stay
    assert b.probability(Atom("ground", "block1")) > 0.9 and b.probability(Atom("on", "block1", "block2")) < 0.1
    assert b.probability(Atom("clear", "block2")) < 0.5            # what names only found objects is read
    assert not b.visible(Atom("ground", "block1"), unseen={"block1"}) and b.visible(Atom("ground", "block1"))
    b.update(reading(b, true))                                     # found again: read again, and the two
    assert b.probability(Atom("on", "block1", "block2")) == pytest.approx(0.5)  # opposite readings balance


def test_a_single_misread_is_outweighed_by_the_prediction():
    b = Belief(OBJECTS, BeliefModel(effects_done={"pick-from": 0.95}))
    true = start_state()
    b.update(reading(b, true))
    b.predict(Action("pick-from", "block1", "block2"), completed=True)
    after = (true - {Atom("on", "block1", "block2"), Atom("free"), Atom("clear", "block1")}
             | {Atom("holding", "block1"), Atom("clear", "block2")})
    b.update(reading(b, after, p=0.8, flip={Atom("holding", "block1")}))         # the hand misread as empty
    assert Atom("holding", "block1") in b.states(1)[0].atoms


def test_the_model_round_trips_and_refuses_bad_values(tmp_path):
    m = BeliefModel(effects_done={"pick": 0.97}, weights={"scene/empty:cup": 0.1}, base_rates={"on": 0.04},
                    fitted_on="test")
    m.save(tmp_path / "belief.json")
    assert BeliefModel.load(tmp_path / "belief.json") == m
    with pytest.raises(ValueError, match="effects_done"):
        BeliefModel(effects_done={"pick": 1.5})
    (tmp_path / "bad.json").write_text('{"format": "tampil-belief-model", "colour": 1}')
    with pytest.raises(ValueError, match="bad.json"):
        BeliefModel.load(tmp_path / "bad.json")


@pytest.mark.parametrize("seed", range(3))
def test_states_given_keep_the_fixed_values_exactly_and_are_the_best_that_do(seed):
    objects = {"block1": "block", "block2": "block", "bowl1": "bowl"}
    b = Belief(objects)
    rng = np.random.default_rng(seed)
    b.update({a: float(rng.uniform(0.02, 0.98)) for a in b.atoms})
    best = b.states(1)[0].atoms
    # the best state's support of block1, read the other way, and a spatial atom and a clear one pinned too
    support = next(a for a in b.options["block1"] if a in best)
    spatial = Atom("left", "block1", "bowl1")
    fixed = {support: False, spatial: spatial not in best, Atom("clear", "bowl1"): True}
    given = b.states_given(fixed, 4)
    assert given
    for s in given:
        assert consistent(s.atoms, objects) == []
        assert all((a in s.atoms) == v for a, v in fixed.items())
        direct = sum(np.log(b.probability(a)) if a in s.atoms else np.log1p(-b.probability(a)) for a in b.atoms)
        assert s.log_prob == pytest.approx(direct, abs=1e-6)
    # the same order as a belief sure of the fixed values (each a factor 1e6 against) offers
    import copy
    sure = copy.deepcopy(b)
    for a, v in fixed.items():
        sure.p[sure.index[a]] = 1 - 1e-6 if v else 1e-6
    soft = sure.states(len(given))
    assert all(all((a in s.atoms) == v for a, v in fixed.items()) for s in soft)
    assert [s.atoms for s in given] == [s.atoms for s in soft]


def test_a_support_read_away_from_where_the_belief_is_sure_still_moves_the_object():
    """The belief near-certain that the steak is on the ground, the reading sure it is not: the state
    given the reading puts it elsewhere, however unlikely (soft conditioning left it on the ground)."""
    objects = {"steak1": "meat", "grill1": "grill"}
    b = Belief(objects)
    truth = {Atom("ground", "steak1"), Atom("free"), Atom("clear", "steak1"), Atom("clear", "grill1")}
    b.update({a: (1 - 1e-4 if a in truth else 1e-4) for a in b.atoms})
    b.update({a: (1 - 1e-4 if a in truth else 1e-4) for a in b.atoms})
    given = b.states_given({Atom("ground", "steak1"): False}, 3)
    assert given and all(Atom("ground", "steak1") not in s.atoms for s in given)
    assert b.states_given({Atom("ground", "steak1"): True, Atom("holding", "steak1"): True}) == []


def test_an_atom_the_reading_leaves_out_starts_unknown_and_keeps_its_prediction():
    b = Belief(OBJECTS)
    true = start_state()
    cup = Atom("empty", "cup1")                        # cup1 is full; its floor is in no camera's view
    b.update({a: p for a, p in reading(b, true).items() if a != cup})
    assert b.probability(cup) == pytest.approx(0.5)   # nothing known, not the base rate
    b.update({a: p for a, p in reading(b, true | {cup}).items() if a != cup})
    assert b.probability(cup) == pytest.approx(0.5)   # a guess left out moves nothing
    b.update(reading(b, true), "inspect")              # seen from above: read
    assert b.probability(cup) < 0.1
