"""The expert's choices on crowded tables and its retries: a retry takes another grasp (the same one
would fail alike), a grasp keeps the hand clear of the neighbours, a tap's turn is followable."""
from __future__ import annotations

import numpy as np

from planner import Action
from sim.expert import GENERATORS, LID_KNOB_GRASP_DEPTH, LID_RETRY_GRASP_DEPTH, Context, Expert, _turn_followable
from sim.keypoint import quaternion_to_matrix
from sim.motion import MotionFailure
from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.tasks import get_task, plan_for
from sim.world import World, WorldConfig


def _world(scene) -> World:
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    return world


def _segments(expert, action, attempt=0):
    return GENERATORS[action.name](Context(expert, [], attempt=attempt), action.args)


def _finger_axis(segment) -> np.ndarray:
    return quaternion_to_matrix(segment.keypoint.quaternion)[:, 1]


def test_a_failed_action_is_counted_and_its_retry_grasps_deeper_across_the_other_faces(make_block, monkeypatch):
    world = _world(SceneSpec(objects=(make_block("block1", 0.5, 0.0),)))
    expert = Expert(world, seed=0, record=False)
    pick = Action("pick", ("block1",))
    first, retry = _segments(expert, pick), _segments(expert, pick, attempt=1)
    assert retry[1].keypoint.position[2] < first[1].keypoint.position[2] - 0.005            # deeper
    assert abs(_finger_axis(first[1]) @ _finger_axis(retry[1])) < 0.05                     # the other faces

    def fail(*args, **kwargs):
        raise MotionFailure("slipped", "test")
    monkeypatch.setattr(expert.motion, "move_to_keypoint", fail)
    for n in (1, 2):
        try:
            expert.execute([pick])
        except MotionFailure:
            pass
        assert expert.failures == {str(pick): n}
        assert Context(expert, []).attempt_of(pick) == n


def test_a_square_block_is_taken_across_the_faces_whose_hand_clears_its_neighbour(make_block):
    # block2 5 mm beside block1's +y face: fingers closing along y would land on it
    world = _world(SceneSpec(objects=(make_block("block1", 0.5, 0.0), make_block("block2", 0.5, 0.055, color="blue"))))
    fingers = _finger_axis(_segments(Expert(world, seed=0, record=False), Action("pick", ("block1",)))[1])
    assert abs(fingers[1]) < 0.1


def test_a_lid_retry_grasps_its_knob_deeper():
    task = get_task("close_jar")
    scene = task.scene(4)
    expert = Expert(_world(scene), seed=4, record=False)
    pick = plan_for(task, scene, expert.world.snapshot())[0]
    assert pick.args[0] == "lid1"
    first, retry = _segments(expert, pick), _segments(expert, pick, attempt=1)
    drop = first[1].keypoint.position[2] - retry[1].keypoint.position[2]
    assert abs(drop - (LID_RETRY_GRASP_DEPTH - LID_KNOB_GRASP_DEPTH)) < 1e-6


def test_a_cup_is_taken_where_the_hand_beside_it_is_clear():
    # a tall bottle beside the cup, towards the base: the hand, horizontal beside the cup, spans 10 cm either
    # side of the fingers, so a radial approach (fingers along y) would put its body on the bottle
    scene = SceneSpec(objects=(ObjectSpec("cup", "cup1", Pose(0.5, 0.0), "yellow"),
                               ObjectSpec("bottle", "bottle1", Pose(0.45, -0.10), "green")))
    first = _segments(Expert(_world(scene), seed=0, record=False), Action("pick", ("cup1",)))
    assert abs(_finger_axis(first[1])[1]) < 0.1                   # fingers not towards the bottle


def test_a_cup_retry_approaches_along_another_wall_normal():
    expert = Expert(_world(SceneSpec(objects=(ObjectSpec("cup", "cup1", Pose(0.5, 0.0), "yellow"),))), seed=0, record=False)
    pick = Action("pick", ("cup1",))
    a0, a1 = (quaternion_to_matrix(_segments(expert, pick, attempt=k)[1].keypoint.quaternion)[:, 2] for k in (0, 1))
    assert a0[0] > 0.99 and a0 @ a1 < 0.5                       # radial first, then another normal


def test_the_tap_is_grasped_with_the_hand_yaw_whose_turn_is_followable():
    task = get_task("turn_tap")
    for seed in (1000, 1001, 1002):
        scene = task.scene(seed)
        expert = Expert(_world(scene), seed=seed, record=False)
        grasp = plan_for(task, scene, expert.world.snapshot())[0]
        assert grasp.name == "grasp"
        ctx = Context(expert, [])
        segments = GENERATORS["grasp"](ctx, grasp.args)
        from pydrake.math import RotationMatrix
        from sim.expert import _turn_angle
        R = RotationMatrix(quaternion_to_matrix(segments[1].keypoint.quaternion))
        assert _turn_followable(ctx, grasp.args[0], segments[1].keypoint.position, R, _turn_angle(ctx, grasp.args[0]))


def test_a_lid_beside_a_tall_neighbour_is_taken_across_its_knobs_long_side():
    # the knob's short side (the lid's x) points at a bottle 9 cm away: the hand's body along the fingers
    # would land on it, so the fingers close across the knob's 6 cm length instead
    lid = ObjectSpec("lid", "lid1", Pose(0.5, 0.0), "orange")
    alone = _segments(Expert(_world(SceneSpec(objects=(lid,))), seed=0, record=False), Action("pick", ("lid1",)))
    assert abs(_finger_axis(alone[1])[0]) > 0.99
    crowded = SceneSpec(objects=(lid, ObjectSpec("bottle", "bottle1", Pose(0.59, 0.0), "green")))
    beside = _segments(Expert(_world(crowded), seed=0, record=False), Action("pick", ("lid1",)))
    assert abs(_finger_axis(beside[1])[1]) > 0.99
