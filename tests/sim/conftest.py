"""Shared fixtures of the sim tests: small scenes and worlds built once per module."""
from __future__ import annotations

import pytest

from sim.scene import ObjectSpec, Pose, SceneSpec
from sim.world import World, WorldConfig


def block(name: str, x: float, y: float, z: float = 0.0, yaw: float = 0.0, color: str = "red",
          size=(0.05, 0.05, 0.05)) -> ObjectSpec:
    return ObjectSpec("block", name, Pose(x, y, z, yaw), color, tuple(size))


@pytest.fixture(scope="session")
def make_block():
    """The `block(name, x, y, z=0, yaw=0, color="red", size=(0.05,)*3)` spec factory."""
    return block


@pytest.fixture(scope="module")
def tabletop_scene() -> SceneSpec:
    """Five objects in front of the robot: three blocks, a cup with particles and a bowl."""
    return SceneSpec(objects=(
        block("block1", 0.50, 0.10, yaw=0.3),
        block("block2", 0.45, -0.15, color="blue"),
        block("block3", 0.36, 0.25, yaw=1.0, color="green"),
        ObjectSpec("cup", "cup1", Pose(0.62, -0.25), "yellow", particles=5),
        ObjectSpec("bowl", "bowl1", Pose(0.66, 0.20), "white"),
    ))


@pytest.fixture(scope="module")
def physics_world(tabletop_scene) -> World:
    """The tabletop scene without cameras (physics only)."""
    return World(tabletop_scene, WorldConfig(cameras=None))


@pytest.fixture(scope="module")
def camera_world(tabletop_scene) -> World:
    """The tabletop scene with the four default 128x128 cameras, settled for 0.2 s."""
    world = World(tabletop_scene)
    world.step(0.2)
    return world
