"""Physics: resting, grasping with the controller, and stacking by dropping."""
from __future__ import annotations

import numpy as np
import pytest

from sim.kinematics import PandaKinematics, scripted_pick
from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.world import World, WorldConfig


def _yaw(X: np.ndarray) -> float:
    return float(np.arctan2(X[1, 0], X[0, 0]))


def test_block_resting_on_table_stays_put_for_2s(make_block):
    block = make_block
    world = World(SceneSpec(objects=(block("block1", 0.5, 0.0, yaw=0.4),)), WorldConfig(cameras=None))
    before = world.snapshot().objects["block1"].pose
    world.step(2.0)
    snap = world.snapshot()
    after = snap.objects["block1"].pose
    assert np.linalg.norm(after[:3, 3] - before[:3, 3]) < 2e-3
    assert abs(_yaw(after) - _yaw(before)) < 0.01
    assert snap.in_contact("block1", "table")
    assert snap.held == frozenset()


def test_arm_tracks_joint_commands(physics_world):
    world = physics_world
    world.reset()
    target = np.array([0.3, -0.5, 0.1, -2.0, 0.0, 1.6, 0.9])
    world.move_to(target, duration=1.5, settle=0.5)
    assert np.max(np.abs(world.q() - target)) < 0.01
    world.set_gripper(0.04)
    assert world.gripper_opening() == pytest.approx(0.04, abs=2e-3)


def test_grasped_block_lifted_by_controller_stays_in_hand(physics_world):
    world = physics_world
    world.reset()
    z0 = world.snapshot().objects["block1"].position[2]
    assert scripted_pick(world, "block1", lift=0.15, kin=PandaKinematics(world.urdf))
    snap = world.snapshot()
    assert snap.held == frozenset({"block1"})
    assert snap.in_contact("block1", "gripper")
    assert not snap.in_contact("block1", "table")
    assert snap.objects["block1"].position[2] > z0 + 0.12
    world.step(1.5)  # keeps holding it
    snap = world.snapshot()
    assert "block1" in snap.held
    assert snap.objects["block1"].position[2] > z0 + 0.12
    # The other objects did not move.
    assert snap.objects["block2"].position == pytest.approx([0.45, -0.15, 0.025], abs=2e-3)


def test_block_dropped_onto_another_ends_on_it(make_block):
    block = make_block
    scene = SceneSpec(objects=(block("base", 0.5, 0.0, size=(0.06, 0.06, 0.05)),
                               block("top", 0.505, 0.004, z=0.10, yaw=0.3, color="blue")))
    world = World(scene, WorldConfig(cameras=None))
    world.step(1.5)
    snap = world.snapshot()
    top, base = snap.objects["top"], snap.objects["base"]
    assert top.position[2] == pytest.approx(0.05 + 0.025, abs=3e-3)
    assert np.linalg.norm(top.position[:2] - base.position[:2]) < 0.02
    assert snap.in_contact("top", "base")
    assert not snap.in_contact("top", "table")
    assert snap.in_contact("base", "table")


def test_particles_stay_in_a_cup_and_joints_hold_their_state():
    scene = SceneSpec(objects=(
        ObjectSpec("cup", "cup1", Pose(0.5, 0.2), particles=8),
        ObjectSpec("drawer", "drawer1", Pose(0.6, -0.2), joint=0.5),
        ObjectSpec("button", "button1", Pose(0.4, -0.1), joint=1.0),
        ObjectSpec("tap", "tap1", Pose(0.45, 0.35), joint=0.0),
    ))
    world = World(scene, WorldConfig(cameras=None))
    world.step(1.0)
    snap = world.snapshot()
    assert snap.objects["cup1"].particles == 8
    assert snap.objects["drawer1"].joint == pytest.approx(0.5, abs=0.02)
    assert snap.objects["button1"].joint == pytest.approx(1.0, abs=0.02)
    assert snap.objects["tap1"].joint == pytest.approx(0.0, abs=0.02)
