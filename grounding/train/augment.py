"""Training-time augmentation of scene batches (`grounding.inputs`): colours and viewpoints that the
training scenes never show, so that a model matches objects by their reference images and places
them by their lifted world points rather than by memorised colours and pixel positions.

    scene, masks = augment(scene, masks, K, np.random.default_rng(seed), AugmentConfig())

- **Colour**: per observation, one hue rotation (about RGB's grey axis), saturation and
  brightness change, applied alike to the cameras' images and the objects' reference images (an
  object keeps matching its reference: a red block and its reference both turn, say, salmon).
- **Object colour** (`object_colour`, off by default): besides, each object on its own, with that
  probability, one hue rotation (any, `object_hue_deg`) and saturation change, applied to its
  pixels in every camera (by the supervision masks: training batches only) and to its reference
  image (whose grey backdrop both leave as it is), so that colour combinations the training palette
  never shows (the harder split's heldout colours) still match by reference.
- **Viewpoint**: per camera, the image a camera turned about its eye by up to `turn_deg` in a random
  direction would see (the harder split's `sim.generate --camera-jitter`): the homography K R K^-1
  resamples RGB, depth, world points and masks (nearest neighbour; what the turned camera sees
  outside the original view has no return). Depth is re-measured along the new optical axis; the
  world points are the same points, so the geometry stays exact.

Only training batches are augmented; masks move with the pixels because they supervise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F


@dataclass(frozen=True)
class AugmentConfig:
    colour: float = 0.5          # probability that an observation's colours change
    hue_deg: float = 45.0        # hue rotation, uniform in +-hue_deg
    saturation: float = 0.3      # saturation scale, uniform in 1 +- saturation
    brightness: float = 0.2      # brightness scale, uniform in 1 +- brightness
    turn: float = 0.5            # probability that a camera is turned
    turn_deg: float = 6.0        # the turn's angle, uniform in [0, turn_deg]
    object_colour: float = 0.0   # probability that an object gets a colour of its own (needs the masks)
    object_hue_deg: float = 180.0

    def __post_init__(self):
        for name in ("colour", "turn", "object_colour"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"AugmentConfig.{name}: a probability in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.turn_deg <= 30.0 or not 0.0 <= self.hue_deg <= 180.0 or not 0.0 <= self.object_hue_deg <= 180.0:
            raise ValueError("AugmentConfig: turn_deg in [0, 30] and hue_deg in [0, 180]")
        if not 0.0 <= self.saturation < 1.0 or not 0.0 <= self.brightness < 1.0:
            raise ValueError("AugmentConfig: saturation and brightness in [0, 1)")


def hue_saturation(rng: np.random.Generator, hue_deg: float, saturation: float) -> np.ndarray:
    """(3, 3) a hue rotation about RGB's grey axis (uniform in +-hue_deg), then a saturation scale
    (uniform in 1 +- saturation): every grey stays as it is."""
    grey = np.full((3, 3), 1.0 / 3.0)
    a = np.radians(rng.uniform(-hue_deg, hue_deg))
    axis = np.ones(3) / np.sqrt(3.0)
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    hue = np.cos(a) * np.eye(3) + np.sin(a) * cross + (1 - np.cos(a)) * np.outer(axis, axis)
    s = rng.uniform(1 - saturation, 1 + saturation)
    return (s * np.eye(3) + (1 - s) * grey) @ hue


def colour_matrices(n: int, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """(n, 3, 3) linear RGB maps: hue rotation about the grey axis, then saturation, then brightness;
    the identity for the observations not drawn (probability 1 - cfg.colour)."""
    out = np.tile(np.eye(3), (n, 1, 1))
    for k in np.flatnonzero(rng.random(n) < cfg.colour):
        hs = hue_saturation(rng, cfg.hue_deg, cfg.saturation)
        out[k] = rng.uniform(1 - cfg.brightness, 1 + cfg.brightness) * hs
    return out


def object_colours(scene: dict, masks: torch.Tensor, rng: np.random.Generator, cfg: AugmentConfig) -> dict:
    """`scene` with each object slot k drawn (probability cfg.object_colour) recoloured by its own
    `hue_saturation` map: its pixels (masks == k + 1) in every camera and its reference image."""
    B, N = scene["references"].shape[:2]
    M = np.tile(np.eye(3), (B, N + 1, 1, 1))                                 # slot 0: background, unchanged
    for b, k in zip(*np.nonzero(rng.random((B, N)) < cfg.object_colour)):
        M[b, k + 1] = hue_saturation(rng, cfg.object_hue_deg, cfg.saturation)
    M = torch.from_numpy(M.astype(np.float32)).to(scene["rgb"].device)
    slot = masks.long().clamp(0, N).to(M.device)                             # (B, C, S, S)
    per_pixel = M[torch.arange(B, device=M.device)[:, None, None, None], slot]    # (B, C, S, S, 3, 3)
    rgb = torch.einsum("bchwij,bcjhw->bcihw", per_pixel, scene["rgb"]).clamp(0.0, 1.0)
    refs = torch.einsum("bkij,bkjhw->bkihw", M[:, 1:], scene["references"]).clamp(0.0, 1.0)
    return dict(scene, rgb=rgb, references=refs)


def _recolour(images: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
    """(B, K, 3, H, W) in [0, 1] through (B, 3, 3) -> clamped to [0, 1]."""
    return torch.einsum("bij,bkjhw->bkihw", M, images).clamp(0.0, 1.0)


def turns(n: int, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """(n, 3, 3) rotations of the camera frame (z forward) about axes perpendicular to the optical
    axis, by angles uniform in [0, turn_deg]; the identity for cameras not drawn."""
    out = np.tile(np.eye(3), (n, 1, 1))
    for k in np.flatnonzero(rng.random(n) < cfg.turn):
        a = np.radians(rng.uniform(0.0, cfg.turn_deg))
        phi = rng.uniform(0.0, 2 * np.pi)
        axis = np.array([np.cos(phi), np.sin(phi), 0.0])
        cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        out[k] = np.cos(a) * np.eye(3) + np.sin(a) * cross + (1 - np.cos(a)) * np.outer(axis, axis)
    return out


def turn_cameras(scene: dict, masks: torch.Tensor | None, K: np.ndarray, R: np.ndarray) -> tuple[dict, torch.Tensor | None]:
    """Resample every camera image of `scene` (B, C, ., S, S) as seen by the camera turned by
    R (B, C, 3, 3) (new camera frame -> old), with intrinsics K (B, C, 3, 3) at S pixels."""
    B, C, _, S, W = scene["rgb"].shape
    v, u = np.meshgrid(np.arange(S) + 0.5, np.arange(W) + 0.5, indexing="ij")
    pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)                           # (P, 3)
    K = np.asarray(K, np.float64).reshape(B * C, 3, 3)
    R = np.asarray(R, np.float64).reshape(B * C, 3, 3)
    ray_new = np.einsum("nij,pj->npi", np.linalg.inv(K), pix)                           # z = 1
    ray_old = np.einsum("nij,npj->npi", R, ray_new)
    src = np.einsum("nij,npj->npi", K, ray_old)
    z = src[..., 2]
    ok = z > 1e-6
    uv = np.where(ok[..., None], src[..., :2] / np.where(ok, z, 1.0)[..., None], -1e3)
    grid = np.stack([uv[..., 0] / W * 2 - 1, uv[..., 1] / S * 2 - 1], -1).reshape(B * C, S, W, 2)
    grid = torch.from_numpy(grid.astype(np.float32))
    scale = torch.from_numpy(np.where(ok, 1.0 / np.where(ok, ray_old[..., 2], 1.0), 0.0)
                             .astype(np.float32).reshape(B * C, 1, S, W))

    def warp(x: torch.Tensor) -> torch.Tensor:
        flat = x.reshape(B * C, *x.shape[2:]).float()
        return F.grid_sample(flat, grid.to(x.device), mode="nearest", padding_mode="zeros",
                             align_corners=False).reshape(x.shape)

    out = dict(scene)
    out["rgb"] = warp(scene["rgb"])
    out["xyz"] = warp(scene["xyz"])
    out["depth"] = warp(scene["depth"]) * scale.to(scene["depth"].device).reshape(B, C, 1, S, W)
    if masks is not None:
        masks = warp(masks[:, :, None])[:, :, 0].round().to(masks.dtype)
    return out, masks


def augment(scene: dict, masks: torch.Tensor | None, K: np.ndarray, rng: np.random.Generator,
            cfg: AugmentConfig = AugmentConfig()) -> tuple[dict, torch.Tensor | None]:
    """A scene batch (and its supervision masks (B, C, S, S)) with colours and viewpoints changed
    (see the module doc); K: (B, C, 3, 3) intrinsics at the batch's resolution."""
    B, C = scene["rgb"].shape[:2]
    if cfg.object_colour > 0:
        if masks is None:
            raise ValueError("AugmentConfig.object_colour needs the batch's object masks")
        scene = object_colours(scene, masks, rng, cfg)
    if cfg.colour > 0:
        M = torch.from_numpy(colour_matrices(B, rng, cfg).astype(np.float32))
        scene = dict(scene, rgb=_recolour(scene["rgb"], M), references=_recolour(scene["references"], M))
    if cfg.turn > 0 and cfg.turn_deg > 0:
        R = turns(B * C, rng, cfg).reshape(B, C, 3, 3)
        scene, masks = turn_cameras(scene, masks, K, R)
    return scene, masks
