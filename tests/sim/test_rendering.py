"""Rendering: non-empty images, metric depth, exact instance masks, canonical views, determinism."""
from __future__ import annotations

import numpy as np
import pytest

from sim.cameras import CameraConfig, CameraSpec
from sim.references import canonical_views, object_masks
from sim.scene import ObjectSpec, Pose, SceneSpec, random_scene
from sim.world import World, WorldConfig


def test_four_cameras_give_non_empty_images(camera_world):
    obs = camera_world.observe()
    assert set(obs.cameras) == {"front", "left_shoulder", "right_shoulder", "wrist"}
    for name, cam in obs.cameras.items():
        assert cam.rgb.shape == (128, 128, 3) and cam.rgb.dtype == np.uint8
        assert cam.depth.shape == (128, 128) and cam.depth.dtype == np.float32
        assert cam.mask.shape == (128, 128)
        assert cam.rgb.std() > 10, name                     # not a blank image
        assert np.all(np.isfinite(cam.depth)) and (cam.depth > 0).mean() > 0.5, name
        assert cam.K[0, 0] > 0 and cam.K[0, 2] == pytest.approx(63.5, abs=0.6)
        assert np.allclose(cam.X_WC[:3, :3] @ cam.X_WC[:3, :3].T, np.eye(3), atol=1e-9)
    assert obs.q.shape == (7,) and obs.ee_pose.shape == (4, 4) and 0.0 <= obs.gripper <= 0.08
    # Every object is seen by the front and at least one shoulder camera.
    for name in ("block1", "block2", "block3", "cup1", "bowl1"):
        assert obs.mask("front", name).sum() > 5, name
        assert max(obs.mask(c, name).sum() for c in ("left_shoulder", "right_shoulder")) > 5, name
    masks = object_masks(obs)
    assert set(masks["cup1"]) == set(obs.cameras)
    assert np.array_equal(masks["cup1"]["front"], obs.cameras["front"].mask == obs.instances.index("cup1") + 1)
    assert obs.mask("front", "robot").sum() > 20
    assert obs.mask("wrist", "robot").sum() > 20       # the fingers are in the wrist view


@pytest.fixture(scope="module")
def top_view():
    """A block under a camera looking straight down from 1 m above the table."""
    top = CameraSpec("top", (0.55, 0.0, 1.0), (0.55, 0.0, 0.0), up=(1.0, 0.0, 0.0), fov_y=np.deg2rad(15.0))
    scene = SceneSpec(objects=(ObjectSpec("block", "box", Pose(0.58, 0.03), "red", (0.06, 0.04, 0.05)),))
    world = World(scene, WorldConfig(cameras=CameraConfig(width=96, height=96, cameras=(top,))))
    return world, world.observe()


def test_depth_is_metric(top_view):
    world, obs = top_view
    cam = obs.cameras["top"]
    box = obs.mask("top", "box")
    assert np.median(cam.depth[box]) == pytest.approx(1.0 - 0.05, abs=2e-3)         # the box top
    assert np.median(cam.depth[obs.mask("top", "table")]) == pytest.approx(1.0, abs=2e-3)


def test_instance_mask_covers_exactly_the_object(top_view):
    world, obs = top_view
    cam = obs.cameras["top"]
    box = obs.mask("top", "box")
    # Exactly the pixels nearer than the table (nothing else is in view).
    assert np.array_equal(box, cam.depth < 0.975)
    # Its area and centre agree with projecting the box through K and X_WC.
    X_CW = np.linalg.inv(cam.X_WC)
    corners = np.array([[x, y, 0.05, 1.0] for x in (0.55, 0.61) for y in (0.01, 0.05)])
    p = (X_CW @ corners.T)[:3]
    uv = (cam.K @ p)[:2] / p[2]
    area = (uv[0].max() - uv[0].min()) * (uv[1].max() - uv[1].min())
    assert box.sum() == pytest.approx(area, rel=0.1)
    rows, cols = np.nonzero(box)
    assert cols.mean() == pytest.approx(uv[0].mean(), abs=1.0)
    assert rows.mean() == pytest.approx(uv[1].mean(), abs=1.0)
    # Red where the box is.
    rgb = cam.rgb[box].astype(float).mean(axis=0)
    assert rgb[0] > 1.5 * rgb[1] and rgb[0] > 1.5 * rgb[2]


def test_canonical_views_show_the_right_object():
    scene = SceneSpec(objects=(
        ObjectSpec("block", "red_block", Pose(0.5, 0.1), "red"),
        ObjectSpec("block", "blue_block", Pose(0.5, -0.1), "blue"),
        ObjectSpec("bowl", "bowl1", Pose(0.65, 0.0), "green"),
    ))
    views = canonical_views(scene, size=32, seed=0)
    assert set(views) == set(scene.names)
    for name, color in (("red_block", 0), ("blue_block", 2), ("bowl1", 1)):
        img = views[name]
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8
        fg = np.any(np.abs(img.astype(int) - views.background).sum(axis=-1, keepdims=True) > 30, axis=-1)
        assert fg.mean() > 0.2, name                      # cropped to the object
        mean = img[fg].astype(float).mean(axis=0)
        assert mean[color] == mean.max(), (name, mean)
    again = canonical_views(scene, size=32, seed=0)
    assert all(np.array_equal(views[n], again[n]) for n in scene.names)
    other = canonical_views(scene, size=32, seed=1)
    assert not np.array_equal(views["red_block"], other["red_block"])  # another random orientation


def test_same_seed_renders_the_same_images():
    scene = random_scene(5, ("block", "block", "cup"))
    a = World(scene, WorldConfig(cameras=CameraConfig(cameras=CameraConfig().cameras[:1]))).observe()
    b = World(random_scene(5, ("block", "block", "cup")),
              WorldConfig(cameras=CameraConfig(cameras=CameraConfig().cameras[:1]))).observe()
    assert np.array_equal(a.cameras["front"].rgb, b.cameras["front"].rgb)
    assert np.array_equal(a.cameras["front"].mask, b.cameras["front"].mask)


def test_meshcat_html_recording(tmp_path):
    from sim.viewer import save_recording, start_meshcat, start_recording

    meshcat = start_meshcat()
    world = World(SceneSpec(objects=(ObjectSpec("block", "block1", Pose(0.5, 0.0)),)),
                  WorldConfig(cameras=None), meshcat=meshcat)
    start_recording(world)
    world.move_to([0.2, -0.6, 0.0, -2.2, 0.0, 1.6, 0.8], duration=0.5)
    path = save_recording(world, tmp_path / "episode.html")
    html = path.read_text()
    assert html.startswith("<!DOCTYPE html>") or "<html" in html[:500]
    assert len(html) > 100_000 and "animation" in html
