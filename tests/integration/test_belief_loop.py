"""The loop with a belief: a misread after a good action is outweighed, k-best repair finds a plan."""
import io

from integration.artifacts import Printer, Storyboard
import pytest

from integration.belief import BeliefModel
from integration.interfaces import ExpertExecutor, OracleGrounder
from integration.loop import Episode, LoopConfig, holds
from planner import Atom
from sim.cameras import DEFAULT_CAMERAS, CameraConfig
from sim.predicates import true_atoms
from sim.tasks import get_task, settled_world


class Unsure(OracleGrounder):
    """The simulator's state read with confidence `p` (a calibrated learned grounder's 0.9, not
    the oracle's certainty), except `misread`: {observation index: {atom: probability}}."""

    name = "unsure"

    def __init__(self, world, p=0.9, misread=None):
        super().__init__(world)
        self.p, self.misread, self.count = p, misread or {}, 0

    def ground(self, observation, objects, references):
        probs = {a: self.p if v else 1 - self.p for a, v in super().ground(observation, objects, references).items()}
        probs.update(self.misread.get(self.count, {}))
        self.count += 1
        return probs


def grounder_truth(world) -> set[Atom]:
    with world.privileged("scorer"):
        return true_atoms(world.snapshot())


def episode(task_name, seed, grounder, belief, cameras=None):
    task = get_task(task_name)
    scene = task.scene(seed)
    world = settled_world(scene, cameras=cameras)
    events = []
    ep = Episode(world, task.name, task.goal(scene), task.objects(scene), grounder(world), ExpertExecutor(seed),
                 LoopConfig(replans=1), seed=seed, on_event=events.append, belief=belief)
    return ep, events


def test_a_misread_hand_after_a_good_pick_does_not_end_the_episode_in_no_plan():
    task = get_task("pick_and_lift")
    held = next(a.args[0] for a in (g.atom for g in task.goal(task.scene(0))) if a.name == "above")
    misread = {1: {Atom("holding", held): 0.1, Atom("free"): 0.9}}       # after the pick: the hand read as empty
    alone, _ = episode("pick_and_lift", 0, lambda w: Unsure(w, misread=misread), None)
    r = alone.run()
    assert not r.success and r.cause == "no_plan", r.reason               # the object is nowhere: no plan
    front = CameraConfig(width=64, height=64, cameras=tuple(c for c in DEFAULT_CAMERAS if c.name == "front"))
    fused, events = episode("pick_and_lift", 0, lambda w: Unsure(w, misread=misread), BeliefModel(), front)
    text, story = io.StringIO(), Storyboard(fused.world)
    fused._listeners += [Printer(text), story]
    r = fused.run()
    assert r.success and r.replans == 0, r.reason
    grounding = [e for e in events if e["event"] == "grounding"]
    assert f"(holding {held})" in grounding[1]["true"] and f"(holding {held})" in grounding[1]["belief"]
    assert any(e["event"] == "prediction" and f"(holding {held})" in e["changed"] for e in events)
    # the doubt the misread leaves is shown: in the printout and on the storyboard's panel
    assert f"(holding {held})" in grounding[1]["doubtful"] and f"belief: " in text.getvalue()
    assert f"(holding {held})" in story.panels[0]["doubt"]


def test_k_best_repair_plans_from_the_next_likeliest_state_when_the_likeliest_has_none():
    task = get_task("pour_from_cup_to_cup")
    scene = task.scene(0)
    cups = [o.name for o in scene.objects if o.kind == "cup"]
    ep, events = episode("pour_from_cup_to_cup", 0, lambda w: Unsure(w), BeliefModel())
    with ep.world.privileged("oracle"):
        truth = true_atoms(ep.world.snapshot())
    full = [c for c in cups if Atom("empty", c) not in truth]
    assert len(full) == 1
    doubt = {0: {Atom("empty", full[0]): 0.6}}       # the full cup read as probably empty: nothing to pour
    ep.grounder.misread = doubt
    state = ep.ground()
    assert Atom("empty", full[0]) in state and ep.plan(state) is None
    plan, start = ep.plan_or_repair(state)
    assert plan is not None and start ^ state == {Atom("empty", full[0])}
    repair = [e for e in events if e["event"] == "repair"]
    assert repair[-1]["solved"] and repair[-1]["flipped"] == [f"-(empty {full[0]})"]
    ep.belief = None                                 # without a belief there is nothing to repair from
    assert ep.plan_or_repair(state) == (None, state)


def test_k_best_repair_passes_over_a_next_state_in_which_the_goal_already_holds():
    task = get_task("pour_from_cup_to_cup")
    ep, events = episode("pour_from_cup_to_cup", 0, lambda w: Unsure(w), BeliefModel())
    with ep.world.privileged("oracle"):
        truth = true_atoms(ep.world.snapshot())
    cups = [o.name for o in task.scene(0).objects if o.kind == "cup"]
    full = next(c for c in cups if Atom("empty", c) not in truth)
    target = next(c for c in cups if c != full)
    # both cups read as probably empty; the target's reading is the least certain, so the next likeliest
    # state has it full: the goal holds there, a plan of no actions, which is no repair
    ep.grounder.misread = {0: {Atom("empty", full): 0.62, Atom("empty", target): 0.55}}
    state = ep.ground()
    assert ep.plan(state) is None and not holds(ep.goal, state)
    plan, start = ep.plan_or_repair(state)
    repair = [e for e in events if e["event"] == "repair"]
    assert repair[0]["goal_holds"] and repair[0]["flipped"] == [f"-(empty {target})"]
    assert plan and start ^ state == {Atom("empty", full)}


def test_an_inspection_moves_the_wrist_camera_over_the_doubt_and_changes_the_belief_only_by_the_new_reading():
    import numpy as np
    from integration.belief import logit, sigmoid
    from integration.inspection import InspectionConfig
    task = get_task("pour_from_cup_to_cup")
    scene = task.scene(0)
    cameras = CameraConfig(width=64, height=64)
    for weight in (1.0, 0.3, 0.0):
        world = settled_world(scene, cameras=cameras)
        events, looked = [], []

        def on_event(e, world=world):
            events.append(e)
            if e["event"] == "grounding" and e["view"] == "inspect":     # what the inspection's pose saw
                looked.append((world.ee_pose().translation(), world.observe().cameras["wrist"]))
        model = BeliefModel(weights={"inspect/empty": weight})
        cups = [o.name for o in scene.objects if o.kind == "cup"]
        grounder = Unsure(world, misread={0: {Atom("empty", cups[1]): 0.5}})     # the second cup's contents in doubt
        ep = Episode(world, task.name, task.goal(scene), task.objects(scene), grounder, ExpertExecutor(0),
                     LoopConfig(), seed=0, on_event=on_event, belief=model, inspection=InspectionConfig(per_decision=1))
        state = ep.ground()
        plan, state = ep.plan_or_repair(state)
        before = ep.belief.probability(Atom("empty", cups[1]))
        others = {a: p for a, p in ep.belief.probabilities().items() if cups[1] not in a.args}
        hand = world.ee_pose().translation()
        if weight == 0.0:                           # a look that cannot tell is not made
            assert not ep.inspect(plan[0]) and ep.result.inspections == 0
            assert ep.belief.probability(Atom("empty", cups[1])) == before
            continue
        assert ep.inspect(plan[0]) and ep.result.inspections == 1 and ep.result.seconds["inspect"] > 0
        (at, obs), = looked
        assert np.linalg.norm(at - hand) > 0.05                                     # the arm moved
        assert np.linalg.norm(world.ee_pose().translation() - hand) < 0.01          # and came back
        target = grounder.positions[cups[1]]
        p_C = np.linalg.inv(obs.X_WC) @ np.append(target, 1.0)
        u, v, w = obs.K @ p_C[:3]
        assert p_C[2] > 0 and 0 <= u / w < 64 and 0 <= v / w < 64                  # the cup is in the wrist's view,
        assert abs(obs.depth[int(v / w), int(u / w)] - p_C[2]) < 0.06                # unoccluded: seen into
        q = 0.9 if Atom("empty", cups[1]) in grounder_truth(world) else 0.1
        expected = sigmoid(logit(before) + weight * (logit(q) - logit(0.5)))
        assert ep.belief.probability(Atom("empty", cups[1])) == pytest.approx(expected, abs=1e-9)
        assert all(ep.belief.probability(a) == p for a, p in others.items())   # what it did not look at: kept
        inspection = next(e for e in events if e["event"] == "inspection")
        assert inspection["moved"] and inspection["back"] and cups[1] in inspection["objects"]
        assert not ep.inspect(plan[0])                                                 # one per decision


@pytest.mark.parametrize("task, looks", [("pour_from_cup_to_cup", False), ("stack_blocks", True)])
def test_an_inspection_with_something_in_the_hand_keeps_its_tilt_and_what_it_holds(task, looks):
    """A closed hand turns only about the vertical to look (a side-held cup tipped would spill and
    slip): the camera looks along its own axis at the point, so a block held from above is looked
    past, and a cup held from the side (its camera level) is not inspected at all."""
    import numpy as np
    from integration.inspection import InspectionConfig, Inspector
    ep, _ = episode(task, 3, OracleGrounder, None, CameraConfig(width=64, height=64))
    plan = ep.plan(ep.ground())
    pick, then = plan[0], plan[1]
    assert pick.name == "pick" and len(then.args) == 2
    outcome = ep.executor.execute(ep.world, pick, tuple(plan[1:]), ep.references)
    assert outcome.completed, outcome.message
    world = ep.world
    tilt = world.ee_pose().rotation().matrix()[2].copy()          # the hand's axes' vertical parts
    inspector = Inspector(world, InspectionConfig())
    with world.privileged("scorer"):
        point = np.asarray(world.snapshot().objects[then.args[1]].position)
    poses = inspector.poses(point)
    for kp in poses:                                                # every pose it would try: the same tilt
        assert np.allclose(kp.matrix()[2, :3], tilt, atol=1e-6) and not kp.gripper_open
    moved, what, _ = inspector.look(point)
    assert moved == looks and bool(poses) == looks, what
    assert np.allclose(world.ee_pose().rotation().matrix()[2], tilt, atol=0.05), what
    assert Atom("holding", pick.args[0]) in grounder_truth(world)   # still held


def goal_reading_misread(task_name, seed, replans):
    """An episode whose belief reaches the goal while the last reading sees one goal atom unmet."""
    task = get_task(task_name)
    scene = task.scene(seed)
    goal = [g.atom for g in task.goal(scene) if not g.negated]
    plan_len = len(task.solution(scene))
    misread = {plan_len: {goal[-1]: 0.3}}          # right after the plan's last action
    world = settled_world(scene)
    events = []
    ep = Episode(world, task.name, task.goal(scene), task.objects(scene), Unsure(world, misread=misread),
                 ExpertExecutor(seed), LoopConfig(replans=replans), seed=seed, on_event=events.append,
                 belief=BeliefModel())
    return ep, events, goal[-1]


def test_a_goal_the_belief_reaches_but_the_reading_does_not_see_is_acted_on_again_not_declared():
    ep, events, atom = goal_reading_misread("pick_and_lift", 0, replans=2)
    r = ep.run()
    unseen = [e for e in events if e["event"] == "unconfirmed"]
    assert len(unseen) == 1 and unseen[0]["reading"] == f"-{atom}" and unseen[0]["belief"][str(atom)] > 0.5
    assert r.success and r.replans == 1 and r.actions > len(r.plans[0]), r.reason   # replanned, acted, then seen
    # with no budget left the episode ends unconfirmed: not a success, and not a false one either
    ep, events, atom = goal_reading_misread("pick_and_lift", 0, replans=0)
    r = ep.run()
    assert not r.success and not r.believed and not r.false_success and r.cause == "goal_unconfirmed", r.reason
    assert str(atom) in r.reason


def test_a_goal_atom_the_reading_cannot_see_rests_on_the_belief():
    ep, _, atom = goal_reading_misread("pick_and_lift", 0, replans=0)
    ep.ground()                                     # the start: the goal's atoms read unmet
    assert atom in ep.unconfirmed() and ep.belief.visible(atom)
    blind = f"scene/{atom.name}:{ep.objects[atom.args[-1]]}"
    ep.belief.model = BeliefModel(weights={blind: 0.0})
    assert not ep.belief.visible(atom) and atom not in ep.unconfirmed()
    ep.belief = None                                # without a belief the reading is the state: nothing to confirm
    assert ep.unconfirmed() == {}


def test_a_goal_atom_of_an_object_the_cameras_did_not_find_rests_on_the_belief():
    ep, events, atom = goal_reading_misread("pick_and_lift", 0, replans=0)
    ep.grounder.unseen = frozenset()
    ep.ground()
    assert atom in ep.unconfirmed()
    ep.grounder.unseen = frozenset(atom.args[:1])                    # the reading did not find the goal's object
    ep.ground()
    assert atom not in ep.unconfirmed()
    assert [e["unseen"] for e in events if e["event"] == "grounding"] == [[], sorted(atom.args[:1])]


def test_stopping_on_the_belief_alone_is_the_ablation_that_declares_the_unseen_goal():
    from dataclasses import replace
    ep, events, atom = goal_reading_misread("pick_and_lift", 0, replans=0)
    ep.config = replace(ep.config, see_goal=False)
    r = ep.run()
    assert r.believed and r.success and not any(e["event"] == "unconfirmed" for e in events), r.reason


class Unreading(Unsure):
    """Unsure, its readings of `empty` of the cups left unread (a floor no camera sees)."""

    def ground(self, observation, objects, references):
        probs = super().ground(observation, objects, references)
        self.unread = frozenset(a for a in probs if a.name == "empty" and objects[a.args[0]] == "cup")
        return probs


@pytest.mark.parametrize("unread", [False, True])
def test_a_goal_atom_the_reading_leaves_unread_rests_on_the_belief(unread):
    task = get_task("pour_from_cup_to_cup")
    ep, events = episode("pour_from_cup_to_cup", 0, lambda w: (Unreading if unread else Unsure)(w), BeliefModel())
    poured = next(g.atom for g in ep.goal if g.negated)               # (not (empty target)): false at the start
    ep.ground()
    ep.belief.p[ep.belief.index[poured]] = 0.02                       # believed poured
    ep.ground()                                                       # the reading says it is still empty
    assert (poured in ep.unconfirmed()) != unread
    assert (ep.belief.probability(poured) == pytest.approx(0.02)) == unread
    logged = [e for e in events if e["event"] == "grounding"][-1]
    assert (str(poured) in logged["unread"]) == unread
