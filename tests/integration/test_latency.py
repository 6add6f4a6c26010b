"""Per-step latencies of the loop: grounding, planning, monitoring, one action.

    pytest tests/integration/test_latency.py --benchmark-enable

With the suite's default `--benchmark-disable` each runs once, as a test of the step itself.
"""
import pytest

from integration.interfaces import ExpertExecutor, OracleGrounder
from integration.loop import Episode, LoopConfig
from planner import Action
from sim.tasks import get_task, settled_world


@pytest.fixture(scope="module")
def kitchen():
    """The largest composition (10 objects, a 12-action plan), settled."""
    task = get_task("compose_kitchen")
    scene = task.scene(0)
    world = settled_world(scene)
    ep = Episode(world, task.name, task.goal(scene), task.objects(scene), OracleGrounder(world), ExpertExecutor(0),
                 LoopConfig())
    return ep


def test_grounding_latency(benchmark, kitchen):
    state = benchmark(kitchen.ground)
    assert len(state) > 20


def test_planning_latency(benchmark, kitchen):
    state = kitchen.ground()
    plan = benchmark(kitchen.plan, state)
    assert plan is not None and len(plan) >= 10


def test_monitoring_latency(benchmark, kitchen):
    state = kitchen.ground()
    plan = kitchen.plan(state)
    effects, go_on = benchmark(kitchen.monitor, state, plan[0], state, plan[1:])
    assert not effects and not go_on   # nothing was executed: the first action's effects are missing


def test_one_action_latency(benchmark):
    """One pick by the expert in physics, from a freshly settled scene each round."""
    task = get_task("pick_and_lift")

    def setup():
        world = settled_world(task.scene(0))
        return (world, Action("pick", "block1")), {}

    outcome = benchmark.pedantic(lambda world, action: ExpertExecutor(0).execute(world, action), setup=setup,
                                 rounds=3, iterations=1)
    assert outcome.completed, outcome.message


def test_belief_latency(benchmark, kitchen):
    """One belief step on the largest composition: predict through an action, fuse a reading, offer the
    five likeliest consistent states (what the loop does per grounding with `--belief`)."""
    from integration.belief import Belief, BeliefModel
    truth = kitchen.grounder.ground(None, kitchen.objects, kitchen.references)
    reading = {a: 0.9 if v else 0.1 for a, v in truth.items()}      # a calibrated grounder's confidence
    plan = kitchen.plan(kitchen.ground())
    belief = Belief(kitchen.objects, BeliefModel())
    belief.update(reading)

    def step():
        belief.predict(plan[0], True)
        belief.update(reading)
        return belief.states(5)

    states = benchmark(step)
    assert len(states) == 5 and states[0].log_prob >= states[-1].log_prob
