"""What a grounder sees, as tensors: the one place where observations become model inputs, so
that training (from the frame cache), evaluation and the runner (live observations) cannot drift.

A *scene* batch holds, for B observations, C cameras at S pixels, N object slots:

    rgb        (B, C, 3, S, S) float in [0, 1]
    depth      (B, C, 1, S, S) float metres (0 = no return)
    xyz        (B, C, 3, S, S) float world coordinates of each pixel, lifted from depth with the
                               camera's intrinsics and extrinsics (0 where there is no return)
    robot      (B, 8)          arm q (7) and gripper opening (m)
    ee         (B, 3)          grasp frame position (the robot's own forward kinematics)
    references (B, N, 3, R, R) float reference image of each object, zero-filled past `count`
    count      (B,)            objects in each observation

Only what a real robot has: images, calibration, joint state, reference images. Object poses and
masks never enter here.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import torch


def lift(depth: np.ndarray, K: np.ndarray, X_WC: np.ndarray) -> np.ndarray:
    """(..., S, S) depth (m), (..., 3, 3) K, (..., 4, 4) X_WC -> (..., S, S, 3) world points
    (0 where depth is 0). Camera frame: z forward, x right, y down; pixel centres at +0.5."""
    S_h, S_w = depth.shape[-2:]
    v, u = np.meshgrid(np.arange(S_h) + 0.5, np.arange(S_w) + 0.5, indexing="ij")
    fx, fy = K[..., 0, 0, None, None], K[..., 1, 1, None, None]
    cx, cy = K[..., 0, 2, None, None], K[..., 1, 2, None, None]
    x = (u - cx) / fx * depth
    y = (v - cy) / fy * depth
    p_C = np.stack([x, y, depth], axis=-1)
    R, t = X_WC[..., :3, :3], X_WC[..., :3, 3]
    p_W = np.einsum("...ij,...hwj->...hwi", R, p_C) + t[..., None, None, :]
    return np.where((depth > 0)[..., None], p_W, 0.0)


def scene_arrays(rgb: np.ndarray, depth_mm: np.ndarray, K: np.ndarray, X_WC: np.ndarray, robot: np.ndarray,
                 ee_pose: np.ndarray, references: np.ndarray, count: np.ndarray) -> dict[str, torch.Tensor]:
    """Cache-layout numpy arrays (already at the model's resolution) -> a scene batch."""
    depth = depth_mm.astype(np.float32) / 1000.0
    xyz = lift(depth, K.astype(np.float64), X_WC.astype(np.float64)).astype(np.float32)
    return {
        "rgb": torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 1, 4, 2, 3).float() / 255.0,
        "depth": torch.from_numpy(depth)[:, :, None],
        "xyz": torch.from_numpy(xyz).permute(0, 1, 4, 2, 3).contiguous(),
        "robot": torch.from_numpy(np.asarray(robot, np.float32)),
        "ee": torch.from_numpy(np.asarray(ee_pose, np.float32)[:, :3, 3].copy()),
        "ee_rotation": torch.from_numpy(np.asarray(ee_pose, np.float32)[:, :3, :3].copy()),
        "references": torch.from_numpy(np.ascontiguousarray(references)).permute(0, 1, 4, 2, 3).float() / 255.0,
        "count": torch.from_numpy(np.asarray(count, np.int64)),
    }


def from_observation(observation, objects: Sequence[str], references: Mapping[str, np.ndarray], size: int,
                     cameras: Sequence[str]) -> dict[str, torch.Tensor]:
    """One live `sim.cameras.Observation` -> a scene batch of one, exactly as the cache would hold it."""
    missing = [c for c in cameras if c not in observation.cameras]
    if missing:
        raise ValueError(f"the observation has no camera {', '.join(missing)} (it has {', '.join(observation.cameras)})")
    cams = [observation.cameras[c] for c in cameras]
    rgb = np.stack([resize_rgb(c.rgb[None], size)[0] for c in cams])
    mm = np.stack([resize_depth(np.round(c.depth * 1000.0).clip(0, 65535).astype(np.uint16)[None], size)[0]
                   for c in cams])
    K = np.stack([scale_intrinsics(c.K, c.rgb.shape[:2], size) for c in cams])
    X = np.stack([c.X_WC for c in cams])
    robot = np.concatenate([observation.q, [observation.gripper]])
    refs = np.stack([np.asarray(references[n], np.uint8) for n in objects])
    return scene_arrays(rgb[None], mm[None], K[None], X[None], robot[None], np.asarray(observation.ee_pose)[None],
                        refs[None], np.array([len(objects)]))


def resize_rgb(rgb: np.ndarray, size: int) -> np.ndarray:
    """(T, H, W, 3) uint8 -> (T, size, size, 3), box filter (an exact block mean for integer factors)."""
    T, H, W, _ = rgb.shape
    if H % size == 0 and W % size == 0:
        f = H // size
        return rgb.reshape(T, size, f, size, W // size, 3).mean(axis=(2, 4)).round().astype(np.uint8)
    from PIL import Image
    return np.stack([np.asarray(Image.fromarray(x).resize((size, size), Image.BOX)) for x in rgb])


def resize_depth(depth: np.ndarray, size: int) -> np.ndarray:
    """(T, H, W) -> (T, size, size), nearest neighbour at the centre of each output pixel."""
    T, H, W = depth.shape
    rows = ((np.arange(size) + 0.5) * H / size).astype(int)
    cols = ((np.arange(size) + 0.5) * W / size).astype(int)
    return depth[:, rows][:, :, cols]


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], size: int) -> np.ndarray:
    """Intrinsics of an (H, W) image resized to (size, size) (pixel centres preserved)."""
    H, W = from_size
    S = np.diag([size / W, size / H, 1.0])
    return S @ K
