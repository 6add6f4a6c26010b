"""`FineNet`: a second, closer look at an action's first keypoint (coarse-to-fine, as RVT-2).

The policy (`policy.model`) predicts an action's first keypoint from where the hand starts, at 64 px a
camera, and every later keypoint of the action relative to the hand: the first one's error is
inherited by the rest. `FineNet` takes
that coarse keypoint p (position and rotation) and looks again at the cameras' full resolution, in a
`window` x `window` crop around p's projection in each camera: colour, the world points of the
crop's pixels relative to p (depth lifted with the calibration) and which pixels have depth.
Conditioned on the action, its arguments' reference images and the coarse rotation, it predicts

    position = p + w_stay * 0 + w_heat * (heat-map point: the windows' cells, softmax-weighted) + offset * tanh(.)
    rotation = gram_schmidt(coarse rotation's two columns + a learned residual)

With `FineConfig.context` (the wrist camera), the hand camera's whole frame, pooled to `window` px with
its points in the camera's own frame (`context_map`), conditions it too: what the hand holds and where
in the hand, which decides where the hand must go for a place, put-in or pour and which no window
around the target shows. With `passes` > 1 it refines again around its own point.

Inputs are only what the robot has (images, calibration, the action, reference images, the coarse
keypoint); the keypoint supervises. It is trained on the first keypoints of the demonstrations (and
of DAgger episodes) with the coarse keypoint drawn around the true one (`FineConfig.noise`,
`rotation_noise_deg`). Only first keypoints of actions that start with a transit are refined
(`FINE_ACTIONS`): at an action's start the hand is away from its target, so a window shows the target,
not the hand; at later keypoints the hand in the window would say where the next keypoint is (the
shortcut the coarse policy learned, which repeats its error).

Training, its caches and installation are `policy.train.fine`.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from common.checkpoints import CheckpointError
from policy.executor import EXPERT_KEYPOINTS, STRAIGHT_FROM_START
from policy.model import actions, gram_schmidt

FORMAT = "tampil-fine"


CHANNELS = 7                  # rgb (3), world point relative to p / scale (3), depth present (1)


FINE_ACTIONS = tuple(sorted(a for a in EXPERT_KEYPOINTS if a not in STRAIGHT_FROM_START and a != "lift"))
"""Actions whose first keypoint is reached by a transit from wherever the hand is (lift only rises)."""


@dataclass(frozen=True)
class FineConfig:
    cameras: tuple[str, ...] = ("front", "left_shoulder", "right_shoulder", "wrist")
    size: int = 128               # camera resolution it reads (the dataset's)
    window: int = 32              # crop pixels per camera (even)
    dim: int = 64                 # conditioning width
    width: int = 48               # channels of the window maps
    scale: float = 0.1            # m: relative points are given in these units (clipped at +-3)
    offset: float = 0.1           # m: bound of the learned offset
    noise: float = 0.025          # m: training coarse-position noise, per axis (normal)
    noise_max: float = 0.08       # m: its norm clipped here
    rotation_noise_deg: float = 15.0   # training coarse-rotation noise: normal angle about a random axis
    rotation_noise_max: float = 45.0
    actions: tuple[str, ...] = FINE_ACTIONS
    passes: int = 1               # at inference: refinements in turn, each window centred on the last
                                  # one's point (chosen by `install --passes`, on validation seeds)
    context: str = ""             # a hand camera whose whole frame (pooled to `window` px, points in its own
                                  # frame) also conditions the stage: what the hand holds and where ("" none)
    steps: int = 1                # leading keypoints of an action it knows: 2 also the one after the approach
                                  # (a step embedding conditions it; samples of `policy.descents`)
    descents: tuple[str, ...] = ()   # actions whose keypoint after the approach (step 1) it refines (steps 2)

    def __post_init__(self):
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "actions", tuple(self.actions))
        object.__setattr__(self, "descents", tuple(self.descents))
        if not self.cameras:
            raise ValueError("FineConfig.cameras: at least one camera")
        if self.window < 4 or self.window % 2 or self.window > self.size:
            raise ValueError(f"FineConfig.window: an even number of pixels in [4, size], got {self.window}")
        unknown = [a for a in self.actions if a not in actions()]
        if unknown:
            raise ValueError(f"FineConfig.actions: unknown {', '.join(unknown)}")
        if self.width < 2 or self.width % 2 or self.dim < 1:
            raise ValueError(f"FineConfig: width an even number >= 2 and dim >= 1, got {self.width}, {self.dim}")
        for name in ("scale", "offset", "noise_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FineConfig.{name}: positive, got {getattr(self, name)!r}")
        if self.noise < 0 or self.rotation_noise_deg < 0:
            raise ValueError("FineConfig: noise and rotation_noise_deg >= 0")
        if not (isinstance(self.passes, int) and self.passes >= 1):
            raise ValueError(f"FineConfig.passes: an integer >= 1, got {self.passes!r}")
        if self.steps not in (1, 2):
            raise ValueError(f"FineConfig.steps: 1 or 2, got {self.steps!r}")
        unknown = [a for a in self.descents if a not in actions()]
        if unknown or (self.descents and self.steps < 2):
            raise ValueError(f"FineConfig.descents: known actions, and only with steps 2; got {', '.join(self.descents)}")
        if self.context and self.context not in self.cameras:
            raise ValueError(f"FineConfig.context: one of the cameras ({', '.join(self.cameras)}) or '', "
                             f"got {self.context!r}")
        if self.context and self.size % self.window:
            raise ValueError(f"FineConfig: with a context, size ({self.size}) a multiple of window ({self.window})")


def window(rgb: np.ndarray, depth_mm: np.ndarray, K: np.ndarray, X_WC: np.ndarray, p: np.ndarray,
           size: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """One camera's (S, S, 3) uint8 colour, (S, S) uint16 depth (mm), K, X_WC and a world point p ->
    ((CHANNELS, size, size) float32 input, (3, size, size) float32 world points relative to p (m, 0
    where no depth)), centred on p's projection (zero outside the image or behind the camera)."""
    from grounding.inputs import lift
    x = np.zeros((CHANNELS, size, size), np.float32)
    rel = np.zeros((3, size, size), np.float32)
    R, t = X_WC[:3, :3], X_WC[:3, 3]
    pc = R.T @ (np.asarray(p, float) - t)
    if pc[2] <= 1e-3:
        return x, rel
    u = K[0, 0] * pc[0] / pc[2] + K[0, 2]
    v = K[1, 1] * pc[1] / pc[2] + K[1, 2]
    H, W = depth_mm.shape
    if not (-size < u < W + size and -size < v < H + size):
        return x, rel
    u0, v0 = int(round(u - size / 2)), int(round(v - size / 2))
    a0, a1 = max(v0, 0), min(v0 + size, H)
    b0, b1 = max(u0, 0), min(u0 + size, W)
    if a0 >= a1 or b0 >= b1:
        return x, rel
    d = np.zeros((size, size), np.float32)
    d[a0 - v0:a1 - v0, b0 - u0:b1 - u0] = depth_mm[a0:a1, b0:b1] / 1000.0
    x[:3, a0 - v0:a1 - v0, b0 - u0:b1 - u0] = rgb[a0:a1, b0:b1].transpose(2, 0, 1) / 255.0
    Kc = np.array(K, float)
    Kc[0, 2] -= u0
    Kc[1, 2] -= v0
    pts = lift(d, Kc, X_WC) - np.asarray(p, float)
    ok = d > 0
    rel[:] = np.where(ok, pts.transpose(2, 0, 1), 0.0)
    x[3:6] = np.clip(rel / scale, -3.0, 3.0)
    x[6] = ok
    return x, rel


def windows(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], p: np.ndarray,
            config: FineConfig) -> tuple[np.ndarray, np.ndarray]:
    """Every camera's (rgb, depth_mm, K, X_WC) -> ((C, CHANNELS, W, W), (C, 3, W, W))."""
    out = [window(*f, p, config.window, config.scale) for f in frames]
    return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])


def context_map(rgb: np.ndarray, depth_mm: np.ndarray, K: np.ndarray, size: int, scale: float) -> np.ndarray:
    """A hand camera's whole (S, S) frame -> (CHANNELS, size, size) float32, average-pooled: colour, the
    points in the camera's own frame / scale (what the hand holds, and where, whatever the hand's pose)
    and the share of pixels with depth."""
    from grounding.inputs import lift
    S = depth_mm.shape[0]
    k = S // size
    d = depth_mm.astype(np.float32) / 1000.0
    ok = (d > 0).astype(np.float32)
    pts = lift(d, np.asarray(K, float), np.eye(4)).astype(np.float32)          # (S, S, 3), camera frame

    def pool(a):                                                                # (S, S, n) -> (size, size, n)
        return a.reshape(size, k, size, k, -1).mean((1, 3))
    valid = pool(ok[..., None])
    x = np.empty((CHANNELS, size, size), np.float32)
    x[:3] = pool(rgb.astype(np.float32) / 255.0).transpose(2, 0, 1)
    x[3:6] = np.clip(pool(pts * ok[..., None]) / np.maximum(valid, 1e-6) / scale, -3.0, 3.0).transpose(2, 0, 1)
    x[6] = valid[..., 0]
    return x


def _conv(i: int, o: int, stride: int = 1) -> nn.Module:
    return nn.Sequential(nn.Conv2d(i, o, 3, stride, 1), nn.GELU())


class FineNet(nn.Module):
    """forward(inputs (B, C, CHANNELS, W, W), rel (B, C, 3, W, W), action (B,), references (B, 2, 3, R, R)
    float, count (B,), rotation (B, 3, 3) coarse[, context (B, CHANNELS, W, W): `context_map`, when
    `FineConfig.context`][, step (B,): the keypoint's index in its action, when `FineConfig.steps` > 1])
    -> {"delta" (B, 3) m (keypoint - p), "rotation" (B, 3, 3), "heat" (B, C, W/2, W/2), "cells" (B, C, W/2, W/2, 3) relative points, "cells_valid"}."""

    def __init__(self, config: FineConfig = FineConfig()):
        super().__init__()
        self.config = c = config
        d = c.dim
        self.action = nn.Linear(len(actions()), d, bias=False)
        self.reference = nn.Sequential(_conv(3, 16, 2), _conv(16, 32, 2), _conv(32, d, 2), nn.AdaptiveAvgPool2d(1),
                                       nn.Flatten())
        self.coarse = nn.Linear(9, d)
        if c.steps > 1:
            self.step = nn.Embedding(c.steps, d)
            nn.init.zeros_(self.step.weight)      # a stage warm-started from a one-step one starts as it was
        if c.context:
            self.context = nn.Sequential(_conv(CHANNELS, 16, 2), _conv(16, 32, 2), _conv(32, d, 2),
                                         nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.condition = nn.Sequential(nn.Linear((5 if c.context else 4) * d, d), nn.GELU(), nn.Linear(d, d))
        self.camera = nn.Embedding(len(c.cameras), d)
        w = c.width
        self.stem = nn.Sequential(_conv(CHANNELS, w // 2), _conv(w // 2, w, 2))
        self.film = nn.Linear(d, 2 * w)
        self.body = nn.Sequential(_conv(w, w), _conv(w, w))
        self.heat = nn.Conv2d(w, 1, 1)
        self.head = nn.Sequential(nn.Linear(2 * w + d, d), nn.GELU(), nn.Linear(d, 2 + 3 + 6))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        with torch.no_grad():            # an untrained stage leans on staying (5% on the heat-map point)
            self.head[-1].bias[0] = 3.0

    def forward(self, inputs, rel, action, references, count, rotation, context=None, step=None) -> dict:
        c = self.config
        B, C = inputs.shape[:2]
        refs = self.reference(references.flatten(0, 1)).unflatten(0, (B, 2))
        refs = refs * (torch.arange(2, device=refs.device)[None] < count[:, None])[..., None]
        a = self.action(F.one_hot(action, len(actions())).float())
        if c.steps > 1:
            a = a + self.step(torch.zeros_like(action) if step is None else step)
        elif step is not None and bool((step > 0).any()):
            raise ValueError("FineNet: this stage knows only an action's first keypoint (steps 1)")
        parts = [a, refs[:, 0], refs[:, 1], self.coarse(rotation.flatten(1))]
        if c.context:
            if context is None:
                raise ValueError(f"FineNet: this stage reads a context map of camera {c.context}")
            parts.append(self.context(context))
        g = self.condition(torch.cat(parts, -1))
        x = self.stem(inputs.flatten(0, 1))
        gamma, beta = self.film(g[:, None] + self.camera.weight[None, :C]).flatten(0, 1)[..., None, None].chunk(2, 1)
        x = self.body(x * (1 + gamma) + beta)                                   # (B*C, width, W/2, W/2)
        valid = F.avg_pool2d(inputs[:, :, 6:7].flatten(0, 1), 2)                # share of pixels with depth
        cells = F.avg_pool2d(rel.flatten(0, 1) * inputs[:, :, 6:7].flatten(0, 1), 2) / valid.clamp_min(1e-6)
        ok = (valid[:, 0] > 0).unflatten(0, (B, C))                             # (B, C, s, s)
        logits = self.heat(x)[:, 0].unflatten(0, (B, C)).masked_fill(~ok, float("-inf"))
        seen = ok.flatten(1).any(-1)
        heat = torch.where(seen[:, None], logits.flatten(1), 0.0).softmax(-1) * seen[:, None]
        cells = cells.unflatten(0, (B, C)).permute(0, 1, 3, 4, 2)              # (B, C, s, s, 3)
        point = (heat[..., None] * cells.flatten(1, 3)).sum(1)
        feats = x.unflatten(0, (B, C)).permute(0, 1, 3, 4, 2).flatten(1, 3)    # (B, C*s*s, width)
        pooled = (heat[..., None] * feats).sum(1)
        out = self.head(torch.cat([pooled, feats.mean(1), g], -1))
        w = out[:, :2].masked_fill(torch.stack([torch.zeros_like(seen), ~seen], -1), float("-inf")).softmax(-1)
        delta = w[:, 1:2] * point + c.offset * torch.tanh(out[:, 2:5])
        R = gram_schmidt(torch.cat([rotation[..., 0], rotation[..., 1]], -1) + out[:, 5:])
        return {"delta": delta, "rotation": R, "heat": heat.unflatten(1, ok.shape[1:]), "cells": cells,
                "cells_valid": ok, "weights": w}


def save_checkpoint(path: str | Path, net: FineNet, train=None, extra: dict | None = None) -> None:
    from common import checkpoints
    checkpoints.write(path, net.state_dict(), {"format": FORMAT, "config": json.dumps(asdict(net.config)),
                                              "train": json.dumps(asdict(train) if train else {}),
                                              "extra": json.dumps(extra or {})})


def load_checkpoint(path: str | Path, device: str = "cpu") -> tuple[FineNet, dict]:
    """(net in eval mode, {"train": ..., **extra}); CheckpointError naming the file when it is missing,
    damaged or not a fine-stage checkpoint."""
    from common import checkpoints
    state, meta = checkpoints.read(path, device, "fine-stage checkpoint")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a fine-stage checkpoint of python -m policy.train.fine (format {meta.get('format')!r})")
    try:
        net = FineNet(FineConfig(**json.loads(meta["config"])))
        net.load_state_dict(state)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{path}: its weights or config do not make a fine stage: {err}") from None
    return net.to(device).eval(), {"train": json.loads(meta.get("train", "{}")), **json.loads(meta.get("extra", "{}"))}


class FineStage:
    """A trained `FineNet` refining the coarse first keypoint of a live observation."""

    def __init__(self, net: FineNet, device: str = "cpu"):
        self.net = net.to(device).eval()
        self.device = device

    @property
    def actions(self) -> tuple[str, ...]:
        return self.net.config.actions

    def corrects(self, action_name: str, step: int) -> bool:
        """Whether it corrects keypoint `step` of `action_name` (the first: `FineConfig.actions`; the
        one after the approach: `FineConfig.descents`)."""
        c = self.net.config
        return (step == 0 and action_name in c.actions) or (step == 1 and action_name in c.descents)

    @torch.no_grad()
    def correct(self, observation, action_name: str, references: list[np.ndarray], keypoint, step: int = 0):
        """The coarse `keypoint` (sim.keypoint.Keypoint) number `step` of `action_name` corrected from
        `observation` (its cameras at the fine stage's resolution) and the arguments' reference images (1 or 2)."""
        from sim.keypoint import Keypoint, matrix_to_quaternion, quaternion_to_matrix
        c = self.net.config
        missing = [k for k in c.cameras if k not in observation.cameras]
        if missing:
            raise ValueError(f"the observation has no camera {', '.join(missing)}")
        frames = []
        for k in c.cameras:
            im = observation.cameras[k]
            if im.rgb.shape[:2] != (c.size, c.size):
                raise ValueError(f"camera {k}: {im.rgb.shape[1]}x{im.rgb.shape[0]} px, the fine stage reads {c.size} px")
            frames.append((im.rgb, np.round(im.depth * 1000).clip(0, 65535).astype(np.uint16), im.K, im.X_WC))
        p = np.asarray(keypoint.position, float)
        R = quaternion_to_matrix(keypoint.quaternion)
        refs = np.zeros((2, *np.asarray(references[0]).shape), np.uint8)
        n = min(len(references), 2)
        refs[:n] = np.stack([np.asarray(r, np.uint8) for r in references[:n]])
        refs = torch.from_numpy(refs.transpose(0, 3, 1, 2)[None] / 255.0).float().to(self.device)
        action = torch.tensor([actions().index(action_name)], device=self.device)
        if step >= c.steps:
            raise ValueError(f"the fine stage knows the first {c.steps} keypoint(s) of an action, not number {step}")
        steps = torch.tensor([int(step)], device=self.device) if c.steps > 1 else None
        context = None
        if c.context:
            rgb, depth, K, _ = frames[c.cameras.index(c.context)]
            context = torch.from_numpy(context_map(rgb, depth, K, c.window, c.scale))[None].to(self.device)
        for _ in range(c.passes):
            x, rel = windows(frames, p, c)
            o = self.net(torch.from_numpy(x)[None].to(self.device), torch.from_numpy(rel)[None].to(self.device),
                         action, refs, torch.tensor([n], device=self.device),
                         torch.from_numpy(R[None].astype(np.float32)).to(self.device), context, steps)
            p = p + o["delta"][0].double().cpu().numpy()
            R = o["rotation"][0].double().cpu().numpy()
        return Keypoint(p, matrix_to_quaternion(R), keypoint.gripper_open)


def load_fine(path: str | Path, device: str = "cpu") -> FineStage:
    net, _ = load_checkpoint(path, device)
    return FineStage(net, device)
