"""Search engines x heuristics: valid plans, optimality, unsolvable tasks and limits."""
import pytest

from planner import SearchConfig, Status, solve
from planner.instantiate import instantiate
from planner.heuristics import HEURISTICS, make
from planner.pddl import parse_domain_text, parse_problem_text
from planner.task import bits

SMALL = [("blocksworld", 5, 1), ("gripper", 3, 1), ("logistics", 2, 2), ("miconic", 3, 3),
         ("rovers-lite", 3, 4), ("ferry", 3, 5)]

CONFIGS = [SearchConfig("lazy_greedy", ("ff", "landmark")), SearchConfig("lazy_greedy", ("ff",)),
           SearchConfig("lazy_greedy", ("landmark",)), SearchConfig("lazy_greedy", ("hadd",), False),
           SearchConfig("eager_greedy", ("ff",), False), SearchConfig("eager_greedy", ("goalcount",), False),
           SearchConfig("astar", ("lmcut",), False), SearchConfig("astar", ("hmax",), False),
           SearchConfig("wastar", ("ff",), False, weight=3), SearchConfig("astar", ("blind",), False)]


@pytest.mark.parametrize("name, size, seed", SMALL)
@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c.search}-{'+'.join(c.heuristics)}")
def test_every_configuration_finds_a_valid_plan(instance, assert_valid, name, size, seed, config):
    d, p = instance(name, size, seed)
    assert_valid(d, p, solve(d, p, config, time_limit=60))


@pytest.mark.parametrize("name, size, seed", [("blocksworld", 5, s) for s in (1, 2, 3)]
                         + [("gripper", 3, 7), ("logistics", 2, 8), ("miconic", 3, 9), ("ferry", 2, 4)])
def test_optimal_searches_agree_on_plan_length(instance, name, size, seed):
    d, p = instance(name, size, seed)
    lengths = {}
    for h in ("lmcut", "hmax", "blind"):
        r = solve(d, p, SearchConfig("astar", (h,), False), time_limit=120)
        assert r.solved
        lengths[h] = r.cost
    assert len(set(lengths.values())) == 1, lengths
    # a greedy plan is never shorter than the optimum
    assert solve(d, p).cost >= lengths["blind"]


@pytest.mark.parametrize("name, size, seed", SMALL)
def test_admissible_heuristics_bound_the_optimum_and_each_other(instance, name, size, seed):
    d, p = instance(name, size, seed)
    opt = solve(d, p, SearchConfig("astar", ("lmcut",), False)).cost
    task = instantiate(d, p)
    s, atoms = task.init, bits(task.init)
    hmax = make("hmax", task).evaluate(s, atoms)[0]
    lmcut = make("lmcut", task).evaluate(s, atoms)[0]
    hadd = make("hadd", task).evaluate(s, atoms)[0]
    assert hmax <= lmcut <= opt
    assert hmax <= hadd


UNSOLVABLE_DOMAIN = """(define (domain one-shot) (:requirements :strips)
  (:predicates (token) (a) (b))
  (:action make-a :parameters () :precondition (token) :effect (and (a) (not (token))))
  (:action make-b :parameters () :precondition (token) :effect (and (b) (not (token)))))"""


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c.search}-{'+'.join(c.heuristics)}")
def test_relaxed_solvable_but_unsolvable_task_is_reported_unsolvable(config):
    d = parse_domain_text(UNSOLVABLE_DOMAIN)
    p = parse_problem_text("(define (problem p) (:domain one-shot) (:init (token)) (:goal (and (a) (b))))", d)
    r = solve(d, p, config)
    assert r.status is Status.UNSOLVABLE and not r.plan


def test_dead_end_heuristics_prove_unsolvability_without_search():
    d = parse_domain_text(UNSOLVABLE_DOMAIN)
    p = parse_problem_text("(define (problem p) (:domain one-shot) (:init) (:goal (a)))", d)
    r = solve(d, p)
    assert r.status is Status.UNSOLVABLE and "unreachable" in r.message


def test_time_limit_is_reported_not_raised(instance):
    d, p = instance("blocksworld", 40, 3)
    r = solve(d, p, SearchConfig("astar", ("blind",), False), time_limit=0.5)
    assert r.status is Status.TIME_LIMIT and r.status.exit_code == 23
    assert r.stats.expanded > 0


def test_memory_limit_is_reported_not_raised(instance):
    d, p = instance("blocksworld", 12, 3)
    r = solve(d, p, SearchConfig("astar", ("blind",), False), memory_limit_mb=1)
    assert r.status is Status.MEMORY_LIMIT and r.status.exit_code == 22


def test_every_heuristic_is_zero_at_a_goal_state_and_registered():
    d = parse_domain_text(UNSOLVABLE_DOMAIN)
    p = parse_problem_text("(define (problem p) (:domain one-shot) (:init (a) (token)) (:goal (a)))", d)
    task = instantiate(d, p)
    for name in HEURISTICS:
        h, _ = make(name, task).evaluate(task.init, bits(task.init))
        assert h == 0, name


def test_same_input_same_plan(instance):
    d, p = instance("blocksworld", 15, 11)
    assert [str(a) for a in solve(d, p).plan] == [str(a) for a in solve(d, p).plan]


def test_lama_first_takes_preferred_operators_from_ff_only_as_fast_downward(instance):
    from planner.heuristics.landmarks import LandmarkCount
    from planner.heuristics.relaxation import FFHeuristic
    from planner.search import lazy_greedy_search
    d, p = instance("logistics", 4, 3)
    task = instantiate(d, p)
    asked = {"ff": 0, "landmark": 0}

    def spy(h, name):
        real = h.evaluate

        def evaluate(state, atoms, applicable=None):
            asked[name] += applicable is not None
            return real(state, atoms, applicable)
        h.evaluate = evaluate
        return h
    ff, lm = spy(FFHeuristic(task), "ff"), spy(LandmarkCount(task), "landmark")
    plan, _ = lazy_greedy_search(task, [ff, lm], preferring=[ff])
    assert plan and asked["ff"] > 0 and asked["landmark"] == 0
    from planner import ALIASES
    assert ALIASES["lama-first"].preferred_from == ("ff",)
    with pytest.raises(ValueError, match="preferred_from"):
        SearchConfig("lazy_greedy", ("ff",), True, preferred_from=("landmark",))
