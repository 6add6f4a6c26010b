"""grounding.augment: colour changes keep objects matching their references; a camera turn gives
what a really turned camera renders."""
import numpy as np
import pytest
import torch

from grounding.train.augment import AugmentConfig, augment, colour_matrices, turn_cameras
from grounding.inputs import resize_depth, resize_rgb, scale_intrinsics
from grounding.inputs import scene_arrays
from sim.cameras import CameraConfig, CameraSpec
from sim.scene import random_scene
from sim.world import World, WorldConfig

SIZE = 64


def _scene_batch(obs, name: str):
    cam = obs.cameras[name]
    rgb = resize_rgb(cam.rgb[None], SIZE)
    mm = resize_depth(np.round(cam.depth * 1000).clip(0, 65535).astype(np.uint16)[None], SIZE)
    K = scale_intrinsics(cam.K, cam.rgb.shape[:2], SIZE)
    refs = np.zeros((1, 1, 16, 16, 3), np.uint8)
    scene = scene_arrays(rgb[None], mm[None], K[None, None], cam.X_WC[None, None], np.zeros((1, 8)),
                         np.eye(4)[None], refs, np.array([1]))
    return scene, K, cam


@pytest.fixture(scope="module")
def views():
    """One scene seen by the front camera and by the same camera turned 5 degrees about its eye."""
    spec = CameraSpec("front", (1.30, 0.0, 0.60), (0.50, 0.0, 0.02), fov_y=np.deg2rad(50.0))
    turned = spec.jittered(np.radians(5.0), np.random.default_rng(3))
    scene = random_scene(2, ("block", "block", "bowl"))
    out = {}
    for name, s in (("front", spec), ("turned", turned)):
        s = CameraSpec(name, s.eye, s.target, up=s.up, fov_y=s.fov_y)
        out[name] = World(scene, WorldConfig(cameras=CameraConfig(width=SIZE, height=SIZE, cameras=(s,)))).observe()
    return out


def test_a_turn_renders_what_a_turned_camera_sees(views):
    scene, K, cam = _scene_batch(views["front"], "front")
    target, _, tcam = _scene_batch(views["turned"], "turned")
    R = cam.X_WC[:3, :3].T @ tcam.X_WC[:3, :3]                # turned camera frame -> original camera frame
    warped, _ = turn_cameras(scene, None, K[None, None], R[None, None])
    seen = target["depth"][0, 0, 0] > 0
    valid = (warped["depth"][0, 0, 0] > 0) & seen
    assert valid.sum() > 0.85 * seen.sum()                       # a 5 degree turn keeps most of the view
    xyz_err = (warped["xyz"] - target["xyz"])[0, 0].norm(dim=0)[valid]
    depth_err = (warped["depth"] - target["depth"])[0, 0, 0][valid].abs()
    assert float(xyz_err.median()) < 0.01 and float(depth_err.median()) < 0.01
    # the untouched view is further from the turned one than the warp is
    plain_err = (scene["xyz"] - target["xyz"])[0, 0].norm(dim=0)[valid]
    assert float(plain_err.median()) > 5 * float(xyz_err.median())


def test_the_identity_turn_and_no_colour_change_leave_a_batch_as_it_is(views):
    scene, K, _ = _scene_batch(views["front"], "front")
    masks = torch.from_numpy(views["front"].cameras["front"].mask[None, None].astype(np.uint8).copy())
    same, same_masks = augment(scene, masks, K[None, None], np.random.default_rng(0), AugmentConfig(colour=0.0, turn=0.0))
    for k in scene:
        assert torch.equal(same[k], scene[k])
    out, out_masks = turn_cameras(scene, masks, K[None, None], np.eye(3)[None, None])
    for k in ("rgb", "depth", "xyz"):
        assert torch.allclose(out[k], scene[k], atol=1e-5)
    assert torch.equal(out_masks, masks)


def test_colour_changes_scene_and_references_alike():
    rng = np.random.default_rng(1)
    M = colour_matrices(64, rng, AugmentConfig(colour=1.0))
    grey = np.full(3, 0.5)
    assert np.allclose(M @ grey / (M @ grey)[:, :1], 1.0)          # grey stays grey (brightness may change)
    assert np.abs(M - np.eye(3)).max() > 0.1                       # colours do change
    red = torch.tensor([0.85, 0.12, 0.12])
    scene = {"rgb": red.view(1, 1, 3, 1, 1).expand(2, 1, 3, 4, 4).clone(),
             "references": red.view(1, 1, 3, 1, 1).expand(2, 1, 3, 2, 2).clone(),
             "depth": torch.ones(2, 1, 1, 4, 4), "xyz": torch.zeros(2, 1, 3, 4, 4)}
    out, _ = augment(scene, None, np.tile(np.eye(3), (2, 1, 1, 1)), np.random.default_rng(4),
                     AugmentConfig(colour=1.0, turn=0.0))
    assert torch.allclose(out["rgb"][:, 0, :, 0, 0], out["references"][:, 0, :, 0, 0])
    assert not torch.allclose(out["rgb"][0], scene["rgb"][0])
    assert out["rgb"].min() >= 0 and out["rgb"].max() <= 1


def test_an_object_colour_changes_that_object_and_its_reference_alone():
    red, blue, table = torch.tensor([0.85, 0.12, 0.12]), torch.tensor([0.1, 0.2, 0.9]), torch.tensor([0.6, 0.5, 0.4])
    B = 8
    rgb = table.view(1, 1, 3, 1, 1).repeat(B, 1, 1, 4, 4)
    rgb[..., :2, :2] = red.view(3, 1, 1)                         # object slot 0: the top-left corner
    rgb[..., 2:, 2:] = blue.view(3, 1, 1)                        # object slot 1: the bottom-right corner
    masks = torch.zeros(B, 1, 4, 4, dtype=torch.uint8)
    masks[..., :2, :2], masks[..., 2:, 2:] = 1, 2
    refs = torch.full((B, 2, 3, 3, 3), 0.5)                      # the grey backdrop
    refs[:, 0, :, 1, 1], refs[:, 1, :, 1, 1] = red, blue         # each object in the middle
    scene = {"rgb": rgb, "references": refs, "depth": torch.ones(B, 1, 1, 4, 4), "xyz": torch.zeros(B, 1, 3, 4, 4)}
    out, out_masks = augment(scene, masks, np.tile(np.eye(3), (B, 1, 1, 1)), np.random.default_rng(2),
                             AugmentConfig(colour=0.0, turn=0.0, object_colour=1.0))
    assert torch.equal(out_masks, masks)
    for k in range(2):                                           # pixels and reference turn alike
        corner = (slice(None, 2), slice(None, 2)) if k == 0 else (slice(2, None), slice(2, None))
        assert torch.allclose(out["rgb"][:, 0, :, corner[0], corner[1]][..., 0, 0], out["references"][:, k, :, 1, 1],
                              atol=1e-6)
    assert torch.allclose(out["rgb"][..., 0, 3], scene["rgb"][..., 0, 3])                 # the table stays
    assert torch.allclose(out["references"][..., 0, 0], refs[..., 0, 0], atol=1e-6)       # so does the backdrop
    changed = (out["rgb"][:, 0, :, 0, 0] - red).abs().amax(-1) > 0.05
    assert changed.sum() >= B - 1                                # (a hue turn near 0 may leave one alike)
    # the two objects turn independently
    assert not torch.allclose(out["rgb"][:, 0, :, 0, 0] - red, out["rgb"][:, 0, :, 3, 3] - blue, atol=0.05)
    with pytest.raises(ValueError, match="masks"):
        augment(scene, None, np.tile(np.eye(3), (B, 1, 1, 1)), np.random.default_rng(2), AugmentConfig(object_colour=1.0))


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="colour"):
        AugmentConfig(colour=1.5)
    with pytest.raises(ValueError, match="turn_deg"):
        AugmentConfig(turn_deg=90.0)
