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


def _seen(world, closed=False):
    th = world.scene.table_height
    return perceive(world.observe(), robot_surface(str(world.urdf), th), th, closed)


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


def test_an_object_in_the_hand_is_a_box_on_the_hand_and_no_obstacle():
    from sim.expert import Expert
    world = _world(ObjectSpec("block", "block1", Pose(0.5, 0.1, 0.0, 0.3)))
    Expert(world, seed=0, record=False).execute([Action("pick", "block1")])
    seen = _seen(world, closed=True)
    assert seen.held is not None
    X_HB, size = seen.held
    o = world.snapshot().objects["block1"]
    X_WH = world.plant.GetBodyByName("panda_hand", world.panda).EvalPoseInWorld(world.plant_context).GetAsMatrix4()
    assert np.linalg.norm((np.linalg.inv(X_WH) @ o.pose)[:3, 3] - X_HB[:3, 3]) < 0.01
    assert np.sort(size)[-1] == pytest.approx(np.sort(2 * o.half_extents)[-1], abs=0.012)
    assert not (np.linalg.norm(seen.centres - o.pose[:3, 3], axis=1) < 0.05).any()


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
