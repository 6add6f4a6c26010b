"""The expert in physics: it solves tasks, annotates what it records, and classifies failures."""
from __future__ import annotations

import numpy as np
import pytest

from planner import Action, Atom
from sim.expert import Expert
from sim.generate import GenerationConfig, make_episode
from sim.keypoint import Keypoint, matrix_to_quaternion
from sim.motion import MotionFailure, MotionPlanner
from sim.predicates import true_atoms
from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.tasks import get_task, plan_for, settled_world
from sim.world import World, WorldConfig


def test_pick_and_lift_episode_is_solved_and_annotated():
    config = GenerationConfig(size=32, cameras=("front", "wrist"), samples=2)
    rec = make_episode("pick_and_lift", 3, config)
    task = get_task("pick_and_lift")
    assert [str(a) for a in rec.plan] == ["(pick block1)", "(lift block1 marker1)"]
    # the success check and the recorded symbolic state agree on the goal
    final = {a for a, v in zip(rec.atoms, rec.steps[-1].state) if v}
    assert all(g.holds(final) for g in task.goal(SceneSpec.from_dict(rec.scene)))
    assert not all(g.holds({a for a, v in zip(rec.atoms, rec.steps[0].state) if v}) for g in task.goal(SceneSpec.from_dict(rec.scene)))
    # one observation at the start and on arrival at each keypoint, `samples` on the way to each
    flags = [s.is_keypoint for s in rec.steps]
    assert flags[0] and sum(flags) == len(rec.keypoints) + 1
    assert len(rec.steps) == (config.samples + 1) * len(rec.keypoints) + 1
    kp = [s.keypoint_index for s in rec.steps]
    assert kp[0] == 0 and kp == sorted(kp) and kp[-1] == len(rec.keypoints) - 1
    assert [s.action_index for s in rec.steps] == [rec.keypoint_actions[k] for k in kp]
    # the grasp: the gripper closes at the third keypoint of pick, open before
    assert [k.gripper_open for k in rec.keypoints[:4]] == [True, True, False, False]
    # intermediate observations lie between keypoints: the ee approaches the next keypoint
    for s in rec.steps[1:]:
        assert s.observation.cameras["front"].rgb.shape == (32, 32, 3)
    arrivals = [s for s in rec.steps if s.is_keypoint][1:]
    for k, s in enumerate(arrivals[:-1]):
        target = rec.keypoints[k].position
        assert np.linalg.norm(s.observation.ee_pose[:3, 3] - target) < 0.02, f"keypoint {k} not reached"
    assert set(rec.references) == set(rec.objects)


def test_stack_blocks_in_physics():
    task = get_task("stack_blocks")
    scene = task.scene(1)
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    plan = plan_for(task, scene, world.snapshot())
    Expert(world, seed=1).execute(plan)
    atoms = true_atoms(world.snapshot())
    assert task.success(world)
    assert {str(a) for a in atoms} >= {"(on block2 block1)", "(on block3 block2)", "(free)"}


def test_failures_are_classified():
    scene = SceneSpec(objects=(ObjectSpec("block", "block1", Pose(0.5, 0.0), "red"),))
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.2)
    motion = MotionPlanner(world)
    down = motion.current_keypoint().quaternion
    with pytest.raises(MotionFailure) as err:   # out of reach
        motion.move_to_keypoint(Keypoint(np.array([1.5, 0.0, 0.3]), down, True))
    assert err.value.cause == "ik_infeasible"
    with pytest.raises(MotionFailure, match="collision") as err:   # inside the table
        motion.move_to_keypoint(Keypoint(np.array([0.4, 0.2, -0.03]), down, True), linear=False)
    assert err.value.cause == "ik_infeasible"
    with pytest.raises(MotionFailure) as err:
        Expert(world).execute([Action("juggle", "block1")])
    assert err.value.cause == "unsupported"


@pytest.mark.parametrize("name,seed", [("turn_tap", 2), ("open_drawer", 3)])
def test_handled_fixtures_are_grasped_turned_and_released(name, seed):
    task = get_task(name)
    scene = task.scene(seed)
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    fixture = scene.objects[0].name
    plan = plan_for(task, scene, world.snapshot())
    assert [a.name for a in plan] == ["grasp", {"turn_tap": "turn-on", "open_drawer": "open-drawer"}[name]]
    trace = Expert(world, seed=seed, record=False).execute(plan)
    snap = world.snapshot()
    assert task.success(world) and snap.held == frozenset()
    assert snap.objects[fixture].joint > 0.75
    # the gripper closes on the handle and opens after the turn / pull
    assert [k.gripper_open for k in trace.keypoints] == [True, True] + [False] * (len(trace.keypoints) - 4) + [True, True]


def test_lid_is_grasped_by_its_knob_across_the_short_side():
    task = get_task("close_jar")
    scene = task.scene(4)
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    Expert(world, seed=4, record=False).execute(plan_for(task, scene, world.snapshot())[:1])
    snap = world.snapshot()
    assert snap.held == frozenset({"lid1"})
    lid = snap.objects["lid1"]
    fingers = world.ee_pose().rotation().matrix()[:, 1]          # the finger axis
    assert abs(fingers @ lid.pose[:3, 0]) > 0.95                  # along the knob's 2 cm side (local x)
    assert world.gripper_opening() < 0.03


def test_broom_sweeps_the_debris_into_the_dustpan():
    task = get_task("sweep_to_dustpan")
    scene = task.scene(4)
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    before = true_atoms(world.snapshot())
    assert Atom("ground", "debris1") in before and Atom("in", "debris1", "dustpan1") not in before
    Expert(world, seed=4, record=False).execute(plan_for(task, scene, world.snapshot()))
    snap = world.snapshot()
    assert task.success(world) and snap.held == frozenset({"broom1"})
    broom = snap.objects["broom1"]
    assert abs(broom.pose[2, 0]) < 0.1      # held at its centre of mass: the broom stays level


def test_pouring_moves_the_particles_into_the_other_cup():
    task = get_task("pour_from_cup_to_cup")
    scene = task.scene(3)
    n = scene.object("cup1").particles
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    assert world.snapshot().objects["cup1"].particles == n > 0
    Expert(world, seed=3, record=False).execute(plan_for(task, scene, world.snapshot()))
    snap = world.snapshot()
    assert task.success(world)
    assert snap.objects["cup1"].particles == 0 and snap.objects["cup2"].particles >= n // 2
    assert snap.held == frozenset({"cup1"}) and snap.objects["cup1"].pose[2, 2] > 0.95   # upright again


def test_pour_rolls_joint_7_down_where_both_rolls_reach():
    """POUR_ROLLS: the demonstrations take one roll (joint 7 turning down, away from the limit the
    side pick leaves it near), so the first keypoint sits on one side of the hand, not on either."""
    from pydrake.math import RotationMatrix
    from sim.expert import GENERATORS, Context
    from sim.keypoint import quaternion_to_matrix
    task = get_task("pour_from_cup_to_cup")
    scene = task.scene(1)                       # a scene where either roll is reachable
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    plan = plan_for(task, scene, world.snapshot())
    expert = Expert(world, seed=1, record=False)
    expert.execute(plan[:1], then=plan[1:])
    assert plan[1].name == "pour"
    ctx = Context(expert, [])
    R0 = ctx.ee[:3, :3]
    segments = GENERATORS["pour"](ctx, plan[1].args)
    tilt = quaternion_to_matrix(segments[1].keypoint.quaternion)
    rel = R0.T @ tilt                            # a roll about the hand's own z
    assert abs(rel[2, 2] - 1) < 1e-6 and np.arctan2(rel[1, 0], rel[0, 0]) < 0
    q_up = ctx.kin.solve(segments[0].keypoint.position, RotationMatrix(R0), q_seed=world.q())
    q_tilt = ctx.kin.solve(segments[1].keypoint.position, RotationMatrix(tilt), q_seed=q_up)
    assert q_tilt[6] < q_up[6]


@pytest.mark.parametrize("seed", [1000, 1001])
@pytest.mark.parametrize("name", ["stack_blocks", "pick_and_lift", "slide_block_to_target", "turn_tap",
                                  "sweep_to_dustpan", "meat_off_grill", "stack_wine", "push_buttons",
                                  "close_jar", "pour_from_cup_to_cup", "open_drawer"])
def test_every_task_is_solved_by_the_planned_expert_in_physics(name, seed):
    """The planner's plan from the grounded start state, executed by the expert in physics,
    makes the task's goal atoms true in the symbolic state computed from the simulator."""
    task = get_task(name)
    scene = task.scene(seed)
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    goal = task.goal(scene)
    start = true_atoms(world.snapshot())
    assert not all(g.holds(start) for g in goal)
    Expert(world, seed=seed).execute(plan_for(task, scene, world.snapshot()))
    assert all(g.holds(true_atoms(world.snapshot())) for g in goal)
    assert task.success(world)


def test_a_second_block_goes_into_a_bowl_that_holds_one():
    """put-in picks a free spot of the interior: the second block lands beside the first, not on it."""
    task = get_task("compose_bowl_two_blocks")
    scene = task.scene(1001)
    world = settled_world(scene)
    plan = plan_for(task, scene, world.snapshot())
    assert [a.name for a in plan] == ["pick", "put-in", "pick", "put-in"]
    Expert(world, seed=1001, record=False).execute(plan)
    atoms = {str(a) for a in true_atoms(world.snapshot())}
    assert {"(in block1 bowl1)", "(in block2 bowl1)", "(free)"} <= atoms
    assert not any(a.startswith("(on block") for a in atoms)


def test_a_tower_of_four_stands():
    task = get_task("compose_stack_four")
    scene = task.scene(1001)
    world = settled_world(scene)
    Expert(world, seed=1001, record=False).execute(plan_for(task, scene, world.snapshot()))
    world.step(1.0)    # it still stands a second later
    snap = world.snapshot()
    assert task.success(world)
    for name in ("block1", "block2", "block3", "block4"):
        assert snap.objects[name].pose[2, 2] > 0.99      # upright
    xy = np.array([snap.objects[f"block{i}"].position[:2] for i in range(1, 5)])
    assert np.linalg.norm(xy - xy[0], axis=1).max() < 0.02


def test_a_button_beside_a_tall_fixture_is_pressed_with_the_hand_turned_clear_of_it():
    """The hand (22 cm along its fingers) turns about the vertical so its body misses a tap 9.5 cm away."""
    scene = SceneSpec((ObjectSpec("tap", "tap1", Pose(0.678, 0.063, yaw=-0.08)),   # compose_kitchen seed 2000011
                       ObjectSpec("button", "button1", Pose(0.635, -0.025, yaw=-1.76))))
    world = settled_world(scene)
    Expert(world, seed=0, record=False).execute([Action("push", ("button1",))])
    assert Atom("open", "button1") in true_atoms(world.snapshot())


def test_a_side_grasped_cup_stays_where_it_is_put_down():
    """Released side grasps leave the cup on the pad (5 mm walls stayed hooked on a finger)."""
    task = get_task("compose_pour_then_place")
    scene = task.scene(2000014)
    world = settled_world(scene)
    Expert(world, seed=2000014, record=False).execute(plan_for(task, scene, world.snapshot()))
    assert task.success(world)


def test_an_unreachable_keypoint_retraces_to_the_undo_keypoint_and_skips_optional_ones(monkeypatch):
    """Segment.undo: a failure returns the arm to where an earlier keypoint left it (a pour stopped
    mid-roll sets the cup upright); Segment.optional: an unreachable optional keypoint is skipped."""
    import sim.expert as ex
    world = settled_world(SceneSpec((ObjectSpec("block", "block1", Pose(0.5, 0.0)),)))
    q = matrix_to_quaternion(world.ee_pose().rotation().matrix())
    start = world.ee_pose().translation()
    reachable = Keypoint(start + [0.0, 0.05, -0.05], q, True)
    far = Keypoint(np.array([2.0, 0.0, 0.3]), q, True)   # out of the arm's reach
    segments = [ex.Segment(reachable, linear=False), ex.Segment(Keypoint(start + [0.05, 0.05, -0.05], q, True), linear=True),
                ex.Segment(far, linear=True, optional=True), ex.Segment(far, linear=True, undo=0)]
    monkeypatch.setitem(ex.GENERATORS, "lift", lambda ctx, args: segments)
    expert = Expert(world, seed=0, record=False)
    with pytest.raises(MotionFailure):
        expert.execute([Action("lift", ("block1", "block1"))])
    np.testing.assert_allclose(world.ee_pose().translation(), reachable.position, atol=0.01)
