"""World building, scene specs, snapshots and kinematics."""
from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.math import RigidTransform

from sim import objects as lib
from sim.kinematics import PandaKinematics
from sim.scene import ObjectSpec, Pose, SceneError, SceneSpec, footprint, random_scene, overlap, rectangle
from sim.world import World, WorldConfig

ALL_KINDS = tuple(lib.KINDS)


def test_every_kind_has_a_pddl_type_of_the_domain():
    from pathlib import Path

    domain = (Path(__file__).parents[2] / "planner" / "domains" / "tabletop.pddl").read_text()
    types = domain.split("(:types")[1].split("(:predicates")[0]
    for info in lib.KINDS.values():
        assert f" {info.pddl_type} " in f" {types} ".replace("\n", " "), info.name
        assert (info.pddl_type in ("block", "cup", "lid", "bottle", "meat", "broom", "debris")) == info.movable


def test_nominal_height_is_the_span_of_a_types_default_parts():
    assert lib.nominal_height("block") == pytest.approx(lib.kind("block").default_size[2])
    assert lib.nominal_height("cup") == pytest.approx(lib.kind("cup").default_size[1])
    assert lib.nominal_height("pad") < 0.005                          # flat: a target on the table
    with pytest.raises(ValueError, match="tabletop"):
        lib.nominal_height("tabletop")


def test_snapshot_reports_types_boxes_and_fixture_contacts(physics_world, tabletop_scene):
    world = physics_world
    world.reset()
    snap = world.snapshot()
    assert set(snap.objects) == {"block1", "block2", "block3", "cup1", "bowl1"}
    b = snap.objects["block1"]
    assert b.kind == "block" and not b.container and b.joint is None
    assert b.half_extents == pytest.approx([0.025] * 3)
    assert b.position == pytest.approx([0.50, 0.10, 0.025], abs=1e-6)   # bbox centre
    assert np.arctan2(b.pose[1, 0], b.pose[0, 0]) == pytest.approx(0.3)
    cup = snap.objects["cup1"]
    assert cup.container and cup.particles == 5
    assert snap.objects["bowl1"].container and snap.objects["bowl1"].particles == 0
    world.step(0.3)
    snap = world.snapshot()
    for name in ("block1", "block2", "block3", "cup1", "bowl1"):
        assert snap.in_contact(name, "table"), name
    assert not snap.in_contact("block1", "block2")
    assert snap.held == frozenset()


@pytest.mark.parametrize("kinds", [
    ("block", "cup", "lid", "bottle", "steak", "chicken", "broom", "debris"),
    ("drawer", "grill", "rack", "dustpan", "tap"),
    ("bowl", "jar", "button", "pad", "marker"),
])
def test_every_kind_builds_and_settles(kinds):
    """Every kind builds, stays where it was put on the table and reports a sane box and type."""
    scene = random_scene(11, kinds)
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.5)
    snap = world.snapshot()
    for spec in scene.objects:
        o = snap.objects[spec.name]
        assert o.kind == spec.pddl_type
        assert np.all(o.half_extents > 0)
        assert o.position[2] - o.half_extents[2] == pytest.approx(0.0, abs=5e-3), spec.name
        start = spec.model()
        assert np.linalg.norm(o.position[:2] - [spec.pose.x, spec.pose.y]) < 0.15, spec.name
        assert snap.in_contact(spec.name, "table") or spec.kind == "marker", spec.name
        assert (o.joint is not None) == (start.articulation is not None)
        if o.joint is not None:
            assert o.joint == pytest.approx(0.0, abs=0.02)


def test_open_drawer_grows_its_box_towards_the_robot():
    closed = World(SceneSpec(objects=(ObjectSpec("drawer", "d", Pose(0.6, 0.0)),)), WorldConfig(cameras=None))
    opened = World(SceneSpec(objects=(ObjectSpec("drawer", "d", Pose(0.6, 0.0), joint=1.0),)), WorldConfig(cameras=None))
    a, b = closed.snapshot().objects["d"], opened.snapshot().objects["d"]
    assert b.joint == 1.0 and a.joint == 0.0
    assert b.half_extents[0] > a.half_extents[0] + 0.05
    assert b.position[0] < a.position[0] - 0.05  # extends along -x (towards the robot)


def test_forward_kinematics_matches_the_ik_helper(physics_world):
    world = physics_world
    world.reset()
    kin = PandaKinematics(world.urdf)
    X = world.ee_pose()
    assert X.translation() == pytest.approx(kin.forward(world.q()).translation(), abs=1e-6)
    R = kin.top_down(0.2)
    q = kin.solve([0.5, 0.1, 0.2], R)
    assert q is not None
    X_goal = kin.forward(q)
    assert X_goal.translation() == pytest.approx([0.5, 0.1, 0.2], abs=2e-3)
    assert X_goal.rotation().matrix()[:, 2] == pytest.approx([0, 0, -1], abs=0.02)
    assert kin.solve([2.0, 0.0, 0.2], R) is None  # out of reach


def test_bad_commands_raise_clear_errors(physics_world):
    with pytest.raises(ValueError, match="7 finite joint angles"):
        physics_world.set_arm_command([0.0] * 6)
    with pytest.raises(ValueError, match="gripper opening"):
        physics_world.set_arm_command(None, gripper=0.2)


def test_same_seed_same_scene_and_no_overlap():
    kinds = ("block", "block", "cup", "bowl", "drawer", "button", "pad")
    a, b = random_scene(7, kinds), random_scene(7, kinds)
    assert a == b
    assert a != random_scene(8, kinds)
    for seed in range(5):
        scene = random_scene(seed, kinds)
        rects = [rectangle(*footprint(o), o.pose.x, o.pose.y, o.pose.yaw) for o in scene.objects]
        for i in range(len(rects)):
            for j in range(i):
                assert not overlap(rects[i], rects[j]), (seed, scene.objects[i].name, scene.objects[j].name)
    assert [o.name for o in a.objects] == ["block1", "block2", "cup1", "bowl1", "drawer1", "button1", "pad1"]


def test_scene_yaml_and_json_round_trip(tmp_path):
    scene = random_scene(3, ("block", "cup", "tap", "steak"))
    assert SceneSpec.from_yaml(scene.to_yaml()) == scene
    scene.save(tmp_path / "s.yaml")
    scene.save(tmp_path / "s.json")
    assert SceneSpec.load(tmp_path / "s.yaml") == scene
    assert SceneSpec.load(tmp_path / "s.json") == scene
    assert json.loads((tmp_path / "s.json").read_text())["objects"][0]["kind"] == "block"


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["objects"][0].update(kind="spaceship"), r"objects\[0\]\.kind: unknown kind 'spaceship'"),
    (lambda d: d["objects"][1].update(name=d["objects"][0]["name"]), r"objects\[1\]\.name: duplicate"),
    (lambda d: d["objects"][0].update(name="Block 1"), r"objects\[0\]\.name: .* not a PDDL name"),
    (lambda d: d["objects"][0].update(name="table"), r"objects\[0\]\.name: 'table' is reserved"),
    (lambda d: d["objects"][0].update(size=[0.05, 0.05]), r"objects\[0\]\.size: block takes"),
    (lambda d: d["objects"][0].update(color="chartreuse"), r"objects\[0\]\.color: unknown colour"),
    (lambda d: d["objects"][0].update(joint=0.5), r"objects\[0\]\.joint: block has no joint"),
    (lambda d: d["objects"][1].update(particles=99), r"objects\[1\]\.particles: cup holds at most"),
    (lambda d: d["objects"][0]["pose"].update(x=3.0), r"objects\[0\]\.pose: .* off the table"),
    (lambda d: d["objects"][0]["pose"].update(w=3.0), r"objects\[0\]\.pose\.w: unknown field"),
    (lambda d: d.update(gripper=1.0), r"gripper: opening must be in"),
    (lambda d: d.update(robot_q=[0, 0]), r"robot_q: expected 7"),
])
def test_bad_spec_gives_error_naming_the_field(mutate, message):
    data = random_scene(1, ("block", "cup")).to_dict()
    mutate(data)
    with pytest.raises(SceneError, match=message):
        SceneSpec.from_dict(data)


def test_bad_file_names_the_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("objects: [{kind: block, name: b1}]\n")
    with pytest.raises(SceneError, match=r"broken.yaml.objects\[0\].pose: missing"):
        SceneSpec.load(path)


def test_reset_restores_the_initial_state(physics_world):
    world = physics_world
    world.reset()
    start = world.snapshot().objects["block2"].pose
    world.move_to([0.3, -0.4, 0.0, -2.2, 0.0, 1.8, 0.8], duration=0.5)
    body = world.plant.GetBodyByName("body", world.plant.GetModelInstanceByName("block2"))
    world.plant.SetFreeBodyPose(world.plant_context, body, world.object_pose("block2") @ RigidTransform([0.05, 0, 0]))
    world.reset()
    assert world.time == 0.0
    assert world.q() == pytest.approx(world.scene.robot_q)
    assert world.snapshot().objects["block2"].pose == pytest.approx(start)
    assert world.commanded[0] == pytest.approx(world.scene.robot_q)


def test_show_cli_writes_images_and_scene(tmp_path):
    from sim.show import main

    assert main(["--seed", "1", "--kinds", "block,cup", "--out", str(tmp_path), "--size", "64",
                 "--settle", "0.1", "--references"]) == 0
    for cam in ("front", "left_shoulder", "right_shoulder", "wrist"):
        for kind in ("rgb", "depth", "mask"):
            assert (tmp_path / f"{cam}_{kind}.png").stat().st_size > 100
    assert (tmp_path / "ref_block1.png").is_file()
    assert SceneSpec.load(tmp_path / "scene.yaml") == random_scene(1, ("block", "cup"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("objects: 3\n")
    assert main(["--scene", str(bad), "--out", str(tmp_path)]) == 2


def test_place_object_sets_a_cup_down_upright_with_its_particles():
    """The benchmark's disturbance: a cup moved elsewhere keeps its contents and stands still;
    a thin lid set down stays flat (a gap under it used to make it chatter and flip)."""
    from sim.predicates import true_atoms
    from planner import Atom
    scene = SceneSpec((ObjectSpec("cup", "cup1", Pose(0.4, -0.15), particles=5),
                       ObjectSpec("lid", "lid1", Pose(0.55, 0.2))))
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    assert world.snapshot().objects["cup1"].particles == 5
    world.place_object("cup1", 0.5, -0.25, 1.0)
    world.place_object("lid1", 0.45, 0.1, 0.0)
    world.step(1.0)
    snap = world.snapshot()
    cup, lid = snap.objects["cup1"], snap.objects["lid1"]
    assert np.allclose(cup.position[:2], [0.5, -0.25], atol=0.01) and cup.particles == 5
    assert np.allclose(lid.position[:2], [0.45, 0.1], atol=0.01) and lid.pose[2, 2] > 0.99
    atoms = true_atoms(snap)
    assert {Atom("ground", "cup1"), Atom("ground", "lid1")} <= atoms
    with pytest.raises(ValueError, match="fixture"):
        World(SceneSpec((ObjectSpec("pad", "pad1", Pose(0.5, 0.0)),)), WorldConfig(cameras=None)).place_object(
            "pad1", 0.4, 0.0, 0.0)
