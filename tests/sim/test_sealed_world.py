"""A sealed world gives truth only inside a declared privileged use."""
import pytest

from sim.cameras import CameraConfig
from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.world import TruthSealed, World, WorldConfig


@pytest.fixture(scope="module")
def world():
    scene = SceneSpec((ObjectSpec("block", "block1", Pose(0.5, 0.05)), ObjectSpec("drawer", "drawer1", Pose(0.55, -0.25)),
                       ObjectSpec("cup", "cup1", Pose(0.45, 0.25), particles=2)))
    w = World(scene, WorldConfig(cameras=CameraConfig(width=16, height=16)))
    w.step(0.05)
    w.seal()
    return w


@pytest.mark.parametrize("read", [lambda w: w.snapshot(), lambda w: w.object_pose("block1"),
                                  lambda w: w.link_pose("drawer1", "drawer"), lambda w: w.particle_bodies,
                                  lambda w: w.place_object("block1", 0.5, 0.1, 0.0),
                                  lambda w: w.observe().mask("front", "block1")],
                         ids=["snapshot", "object_pose", "link_pose", "particle_bodies", "place_object", "mask"])
def test_truth_raises_outside_a_privileged_use(world, read):
    with pytest.raises(TruthSealed):
        read(world)


def test_a_privileged_use_reads_truth_and_is_counted(world):
    before = world.privileged_uses["scorer"]
    with world.privileged("scorer"):
        assert "block1" in world.snapshot().objects
        assert world.observe().mask("front", "block1").shape == (16, 16)
    assert world.privileged_uses["scorer"] == before + 1
    with pytest.raises(TruthSealed):      # the use ends with its block
        world.snapshot()
    with pytest.raises(ValueError, match="unknown privileged use"):
        with world.privileged("policy"):
            pass


def test_what_a_robot_has_stays_readable(world):
    obs = world.observe()
    assert all(c.mask is None and c.depth.shape == (16, 16) for c in obs.cameras.values())
    assert world.q().shape == (7,) and world.gripper_opening() > 0 and world.ee_pose() is not None
    with world.privileged("scorer"):                 # the same images, masks beside them (rendered only here)
        full = world.observe()
    for name, c in obs.cameras.items():
        assert full.cameras[name].mask is not None
        assert (full.cameras[name].rgb == c.rgb).all() and (full.cameras[name].depth == c.depth).all()
