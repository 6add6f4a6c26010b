"""sim.obstacles: the obstacles seen in depth, and motion planned around them on a sealed world."""
import numpy as np
import pytest

from planner import Action
from sim.keypoint import Keypoint
from sim.motion import MotionPlanner
from sim.obstacles import PerceptionConfig, perceive, robot_surface
from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.world import World


def _world(*objects):
    w = World(SceneSpec(tuple(objects)))
    w.step(0.3)
    return w


@pytest.fixture(scope="module")
def scene_world():
    return _world(ObjectSpec("block", "block1", Pose(0.45, 0.2, 0.0, 0.4)), ObjectSpec("drawer", "drawer1", Pose(0.6, -0.2)),
                  ObjectSpec("cup", "cup1", Pose(0.4, -0.05)))


def _seen(world):
    th = world.scene.table_height
    return perceive(world.observe(), robot_surface(str(world.urdf), th), th)


def test_every_object_is_covered_to_its_height_and_nothing_else_is_seen(scene_world):
    seen = _seen(scene_world)
    snap = scene_world.snapshot()
    th = scene_world.scene.table_height
    anywhere = np.zeros(len(seen), bool)
    for name, o in snap.objects.items():
        c, h = o.pose[:3, 3], o.half_extents
        radius = np.linalg.norm(h[:2])
        near = np.linalg.norm(seen.centres[:, :2] - c[:2], axis=1) <= radius + 0.02
        anywhere |= near
        assert near.sum() * 0.015 ** 2 > 0.5 * (2 * h[0]) * (2 * h[1]), name     # most of its footprint
        top = (seen.centres[near, 2] + seen.sizes[near, 2] / 2).max() - th
        assert abs(top - (c[2] + h[2] - th)) < 0.015, (name, top)
    assert anywhere.all(), seen.centres[~anywhere]       # neither the robot nor the table is an obstacle
    assert seen.held is None


def test_an_object_in_the_hand_is_boxes_on_the_hand_and_no_obstacle():
    from sim.expert import Expert
    world = _world(ObjectSpec("block", "block1", Pose(0.5, 0.1, 0.0, 0.3)))
    Expert(world, seed=0, record=False).execute([Action("pick", "block1")])
    seen = _seen(world)
    assert seen.held is not None
    o = world.snapshot().objects["block1"]
    X_WH = world.plant.GetBodyByName("panda_hand", world.panda).EvalPoseInWorld(world.plant_context).GetAsMatrix4()
    lo = np.min([X[:3, 3] - s / 2 for X, s in seen.held], axis=0)
    hi = np.max([X[:3, 3] + s / 2 for X, s in seen.held], axis=0)
    assert np.linalg.norm((np.linalg.inv(X_WH) @ o.pose)[:3, 3] - (lo + hi) / 2) < 0.01
    assert np.sort(hi - lo)[-1] == pytest.approx(np.sort(2 * o.half_extents)[-1], abs=0.012)
    assert not (np.linalg.norm(seen.centres - o.pose[:3, 3], axis=1) < 0.05).any()


def test_something_caught_on_the_open_hand_moves_with_it():
    """Nothing floats: a block lifted and the fingers opened wide around it at once (it is still between
    them) is on the hand, not a column from the table up to the hand."""
    from sim.expert import Expert
    world = _world(ObjectSpec("block", "block1", Pose(0.5, 0.1, 0.0, 0.3)))
    Expert(world, seed=0, record=False).execute([Action("pick", "block1")])
    world.set_arm_command(None, 0.08)
    world.step(0.01)                           # opened, the block not yet fallen out of the hand's reach
    seen = _seen(world)
    assert seen.held is not None
    g = world.ee_pose().translation()
    assert not (np.linalg.norm(seen.centres[:, :2] - g[:2], axis=1) < 0.02).any()


def test_a_goal_inside_what_the_cameras_see_is_refused_on_a_sealed_world(scene_world):
    scene_world.seal()
    motion = MotionPlanner(scene_world, seed=0, perception=PerceptionConfig())
    with scene_world.privileged("scorer"):
        drawer = scene_world.snapshot().objects["drawer1"].pose[:3, 3]
    down = np.array([0.0, 1.0, 0.0, 0.0])       # grasp frame pointing down
    inside = Keypoint(drawer + [0, 0, 0.01], down, True)
    above = Keypoint(drawer + [0, 0, 0.25], down, True)
    assert motion.reachable([inside, above]) == [False, True]
    assert len(motion.last_obstacles) > 50


def test_a_held_thing_may_touch_the_table_a_little_and_not_go_through_it():
    from sim.expert import Expert
    world = _world(ObjectSpec("block", "block1", Pose(0.5, 0.1, 0.0, 0.3)))
    Expert(world, seed=0, record=False).execute([Action("pick", "block1")])
    o = world.snapshot().objects["block1"]
    bottom = o.pose[2, 3] - o.half_extents[2] - world.scene.table_height     # how far the block is lifted
    motion = MotionPlanner(world, seed=0, perception=PerceptionConfig())
    here = motion.current_keypoint()

    def lowered(depth):                     # the block's bottom `depth` into the table
        return Keypoint(here.position - [0, 0, bottom + depth], here.quaternion, False)
    assert motion.reachable([lowered(0.004), lowered(0.04)]) == [True, False]
