"""Physics: resting, grasping with the controller, and stacking by dropping."""
from __future__ import annotations

import numpy as np
import pytest

from planner.symbols import Atom
from sim.kinematics import PandaKinematics, scripted_pick
from sim.predicates import true_atoms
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
    assert {Atom("holding", "block1")} <= true_atoms(snap) and Atom("free") not in true_atoms(snap)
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
    atoms = true_atoms(snap)
    assert {Atom("on", "top", "base"), Atom("above", "top", "base"), Atom("ground", "base"),
            Atom("clear", "top")} <= atoms
    assert Atom("ground", "top") not in atoms and Atom("clear", "base") not in atoms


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


def test_pushing_a_button_with_the_closed_gripper_presses_it():
    world = World(SceneSpec(objects=(ObjectSpec("button", "button1", Pose(0.5, 0.05)),)), WorldConfig(cameras=None))
    kin = PandaKinematics(world.urdf)
    b = world.snapshot().objects["button1"]
    top = b.position[2] + b.half_extents[2]
    R = kin.top_down(0.0)
    world.set_gripper(0.0)
    for dz in (0.08, 0.0, -0.015):
        world.move_to(kin.solve([0.5, 0.05, top + dz], R, q_seed=world.q()), 1.0, settle=0.2)
    snap = world.snapshot()
    assert snap.objects["button1"].joint == pytest.approx(1.0, abs=0.05)
    assert snap.in_contact("gripper", "button1")
    world.move_to(kin.solve([0.5, 0.05, top + 0.1], R, q_seed=world.q()), 1.0, settle=0.5)
    snap = world.snapshot()
    assert snap.objects["button1"].joint == pytest.approx(1.0, abs=0.05)  # stays pressed
    assert not snap.in_contact("gripper", "button1")


def test_lid_rests_on_the_jar_rim():
    jar = ObjectSpec("jar", "jar1", Pose(0.5, 0.0))
    lid = ObjectSpec("lid", "lid1", Pose(0.5, 0.0, z=jar.resolved_size[1] + 0.005))
    world = World(SceneSpec(objects=(jar, lid)), WorldConfig(cameras=None))
    world.step(1.0)
    snap = world.snapshot()
    assert snap.in_contact("lid1", "jar1") and not snap.in_contact("lid1", "table")
    assert Atom("on", "lid1", "jar1") in true_atoms(snap) and Atom("open", "jar1") not in true_atoms(snap)
    bottom = snap.objects["lid1"].position[2] - snap.objects["lid1"].half_extents[2]
    assert bottom == pytest.approx(jar.resolved_size[1], abs=3e-3)


def test_particles_dropped_into_a_cup_are_counted_in_it():
    from pydrake.math import RigidTransform

    scene = SceneSpec(objects=(ObjectSpec("cup", "src", Pose(0.5, 0.3), particles=6),
                               ObjectSpec("cup", "dst", Pose(0.5, 0.0))))
    world = World(scene, WorldConfig(cameras=None))
    assert world.snapshot().objects["src"].particles == 6
    rng = np.random.default_rng(0)
    for i, body in enumerate(world.particle_bodies):  # pour: release them 5-15 cm above the rim
        world.plant.SetFreeBodyPose(world.plant_context, body,
                                    RigidTransform([0.5 + rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), 0.14 + 0.02 * i]))
    world.step(1.0)
    snap = world.snapshot()
    assert snap.objects["src"].particles == 0
    assert snap.objects["dst"].particles >= 5


def test_pulling_the_grasped_drawer_handle_opens_the_drawer():
    spec = ObjectSpec("drawer", "drawer1", Pose(0.62, 0.0))
    world = World(SceneSpec(objects=(spec,)), WorldConfig(cameras=None))
    kin = PandaKinematics(world.urdf)
    depth, _, height = spec.resolved_size
    hx, hz = 0.62 - depth / 2 - 0.04, 0.01 + (height - 0.02) / 2 + 0.012  # on the handle bar
    R = kin.top_down(np.pi / 2, symmetry=np.pi)  # fingers close along y, across the vertical bar
    for z in (hz + 0.1, hz):
        world.move_to(kin.solve([hx, 0, z], R, q_seed=world.q()), 1.2, gripper=0.04, settle=0.2)
    world.set_gripper(0.0, 0.6)
    assert world.snapshot().held == frozenset({"drawer1"})
    world.follow([0.6 * k for k in range(1, 5)], kin.path(world.q(), [([hx - 0.03 * k, 0, hz], R) for k in range(1, 5)]))
    world.step(2.7)
    world.set_gripper(0.08, 0.5)
    world.move_to(kin.solve([hx - 0.12, 0, hz + 0.1], R, q_seed=world.q()), 1.0, settle=0.3)
    snap = world.snapshot()
    assert snap.objects["drawer1"].joint == pytest.approx(0.12 / (0.8 * depth), abs=0.05)
    assert snap.held == frozenset()


def test_turning_the_grasped_tap_lever_turns_it_on():
    x0, y0 = 0.5, -0.1
    spec = ObjectSpec("tap", "tap1", Pose(x0, y0))
    world = World(SceneSpec(objects=(spec,)), WorldConfig(cameras=None))
    kin = PandaKinematics(world.urdf)
    z = spec.resolved_size[0] + 0.012

    def lever_end(theta, dz=0.0):  # 7 cm along the lever, fingers closing across it
        return [x0 - 0.07 * np.sin(theta), y0 + 0.07 * np.cos(theta), z + dz], kin.top_down(theta, symmetry=np.pi)

    for dz in (0.1, 0.0):
        p, R = lever_end(0.0, dz)
        world.move_to(kin.solve(p, R, q_seed=world.q()), 1.2, gripper=0.05, settle=0.2)
    world.set_gripper(0.0, 0.6)
    snap = world.snapshot()
    assert snap.held == frozenset({"tap1"}) and snap.objects["tap1"].joint < 0.05
    world.follow(np.linspace(0.4, 3.6, 9), kin.path(world.q(), [lever_end(t) for t in np.linspace(0, np.pi / 2, 10)[1:]]))
    world.step(4.0)
    world.set_gripper(0.08, 0.5)
    p, R = lever_end(np.pi / 2, 0.1)
    world.move_to(kin.solve(p, R, q_seed=world.q()), 1.0, settle=0.3)
    assert world.snapshot().objects["tap1"].joint > 0.9
