"""Encoders shared by the grounders (and, later, the policy): pixels, references, robot state,
and the lift that locates each referenced object in 3D.

- `PixelStem`: per camera, a small convolutional stem over RGB (+ depth + lifted xyz) at S
  pixels -> a feature map at S/4, patch tokens at S/`patch` and its first layer's map at S/2.
- `ReferenceEncoder`: a reference image -> one token.
- `fourier(x)`: sin/cos features of world coordinates (positions the transformer can compare).
- `locate(queries, keys, xyz, valid)`: each object's attention over every camera's pixels,
  a soft segmentation; the attention-weighted mean of the pixels' world points is where the
  object is (sub-pixel, metric, from depth and calibration only). `locate_objects` is the
  grounders' use of it: keys at S/4, or at S/2 (`stride` 2: the S/4 keys upsampled plus a
  projection of the stem's S/2 map; a 64 px camera's cells are then about 3 cm, not 6).
- `AtomModel`: what every grounder shares: per-predicate calibration buffers, the forward
  contract (encode once, decode every atom row), argument gathering and the pairwise geometry.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F


FOURIER = 6 * 2 * 3     # features of fourier(xyz) at its default bands


def fourier(x: torch.Tensor, bands: int = 6, scale: float = 1.0) -> torch.Tensor:
    """(..., 3) metres -> (..., 3 * 2 * bands): sin and cos at wavelengths 2 m / 2^k."""
    freqs = (2.0 ** torch.arange(bands, device=x.device, dtype=x.dtype)) * math.pi / scale
    ang = x[..., None] * freqs
    return torch.cat([ang.sin(), ang.cos()], dim=-1).flatten(-2)


class PixelStem(nn.Module):
    def __init__(self, in_channels: int, dim: int, patch: int):
        super().__init__()
        if patch % 4:
            raise ValueError(f"patch must be a multiple of 4 (the stem's stride), got {patch}")
        self.patch = patch
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, 32, 3, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(32, dim, 3, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(dim, dim, 3, padding=1))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, C, ch, S, S) -> (features (B, C, dim, S/4, S/4), patch tokens (B, C * (S/patch)^2, dim),
        the first layer's map (B, C, 32, S/2, S/2))."""
        B, C = x.shape[:2]
        early = self.conv[1](self.conv[0](x.flatten(0, 1)))
        f = self.conv[2:](early)
        k = self.patch // 4
        tokens = F.avg_pool2d(f, k).flatten(2).transpose(1, 2)          # (B*C, P, dim)
        return f.unflatten(0, (B, C)), tokens.reshape(B, -1, f.shape[1]), early.unflatten(0, (B, C))


class ReferenceEncoder(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(3, 32, 3, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(64, dim, 3, stride=2, padding=1), nn.GELU(),
            nn.AdaptiveAvgPool2d(1))

    def forward(self, refs: torch.Tensor) -> torch.Tensor:
        """(B, N, 3, R, R) -> (B, N, dim)."""
        B, N = refs.shape[:2]
        return self.conv(refs.flatten(0, 1)).flatten(1).unflatten(0, (B, N))


def pool_points(xyz: torch.Tensor, factor: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, C, 3, S, S) world points (0 = none) -> (mean of the valid points in each factor x factor
    cell (B, C, 3, S/f, S/f), validity (B, C, S/f, S/f))."""
    B, C = xyz.shape[:2]
    flat = xyz.flatten(0, 1)
    valid = (flat.abs().sum(1, keepdim=True) > 0).float()
    s = F.avg_pool2d(flat * valid, factor)
    n = F.avg_pool2d(valid, factor)
    mean = s / n.clamp_min(1e-6)
    return mean.unflatten(0, (B, C)), (n[:, 0] > 0).unflatten(0, (B, C))


def locate(queries: torch.Tensor, keys: torch.Tensor, xyz: torch.Tensor, valid: torch.Tensor,
           temperature: float = 1.0, window: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """queries (B, N, D), keys (B, P, D), xyz (B, P, 3), valid (B, P) ->
    (position (B, N, 3), spread (B, N, 3): the weighted standard deviation, attention (B, N, P)).
    `window` > 0 (m): position and spread from the attention within that distance of the most
    attended point only (mode-seeking: attention that leaks onto other objects cannot pull the
    position towards them); the attention returned is the whole one."""
    logits = torch.einsum("bnd,bpd->bnp", queries, keys) / (math.sqrt(queries.shape[-1]) * temperature)
    logits = logits.masked_fill(~valid[:, None, :], float("-inf"))
    att = logits.softmax(-1)
    w = att
    if window > 0 and att.shape[1] and att.shape[2]:
        top = att.argmax(-1)                                                              # (B, N)
        centre = torch.gather(xyz, 1, top[..., None].expand(-1, -1, 3))                 # (B, N, 3)
        near = torch.cdist(centre, xyz) < window                                        # (B, N, P)
        w = att * near
        w = w / w.sum(-1, keepdim=True).clamp_min(1e-12)
    pos = torch.einsum("bnp,bpk->bnk", w, xyz)
    var = torch.einsum("bnp,bpk->bnk", w, xyz.square()) - pos.square()
    return pos, var.clamp_min(0).add(1e-8).sqrt(), att


def locate_objects(model: nn.Module, objects: torch.Tensor, features: torch.Tensor, early: torch.Tensor,
                   xyz: torch.Tensor, stride: int, window: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A grounder's `locate` over its stem's maps: object tokens (B, N, d), features (B, C, d, S/4,
    S/4), early (B, C, 32, S/2, S/2), xyz (B, C, 3, S, S) -> (position (B, N, 3), spread (B, N, 3),
    attention (B, N, C, S/stride, S/stride)). Reads the model's `query`, `key` (1x1 conv on the
    features) and, at stride 2, `fine` (1x1 conv on the early map); `window`: as `locate`'s."""
    B, C = features.shape[:2]
    keys = model.key(features.flatten(0, 1))
    if stride == 2:
        keys = F.interpolate(keys, scale_factor=2, mode="bilinear", align_corners=False) + model.fine(early.flatten(0, 1))
    elif stride != 4:
        raise ValueError(f"locate stride must be 2 or 4, got {stride}")
    s = keys.shape[-2:]
    keys = keys.unflatten(0, (B, C)).permute(0, 1, 3, 4, 2).reshape(B, -1, keys.shape[1])
    pts, valid = pool_points(xyz, stride)
    pts = pts.permute(0, 1, 3, 4, 2).reshape(B, -1, 3)
    pos, spread, att = locate(model.query(objects), keys, pts, valid.reshape(B, -1), window=window)
    return pos, spread, att.unflatten(2, (C, *s))


def gather_slots(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, k), idx (B, A) object slots -> (B, A, k), zero where idx < 0 (a missing argument)."""
    if x.shape[1] == 0:       # a scene without objects: only arity-0 atoms
        return x.new_zeros(*idx.shape, x.shape[-1])
    g = torch.gather(x, 1, idx.clamp_min(0)[..., None].expand(-1, -1, x.shape[-1]))
    return g * (idx >= 0)[..., None]


GEOMETRY = 15
"""Pairwise geometry features of an atom row: (a - b, a - hand, b - hand, spread a, spread b)."""


def pair_geometry(enc: dict, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, A, GEOMETRY) from the located positions and spreads of the rows' arguments (zero where
    an argument is missing), scaled to about unit size (decimetres)."""
    pa, pb = gather_slots(enc["position"], a), gather_slots(enc["position"], b)
    ee = enc["ee"][:, None]
    has_a, has_b = (a >= 0)[..., None], (b >= 0)[..., None]
    geo = [(pa - pb) * has_b, (pa - ee) * has_a, (pb - ee) * has_b,
           gather_slots(enc["spread"], a), gather_slots(enc["spread"], b)]
    return 10 * torch.cat(geo, -1)


CAMERAS = ("front", "left_shoulder", "right_shoulder", "wrist")


@dataclass(frozen=True)
class SceneConfig:
    """What every scene encoder reads (cameras, their size, depth) and answers (objects located,
    converse pairs), and its width: the fields the grounders share."""
    size: int = 64                         # pixels per camera (square)
    cameras: tuple[str, ...] = CAMERAS
    depth: bool = True
    locate: bool = True
    locate_stride: int = 2                 # pixels of the S/locate_stride cells `locate` attends over
    locate_window: float = 0.0             # m: positions from the attention this near its peak (0: all of it)
    converse: bool = True
    dim: int = 64

    def __post_init__(self):
        if not self.cameras:
            raise ValueError("at least one camera")
        if self.locate_stride not in (2, 4):
            raise ValueError(f"locate_stride must be 2 or 4, got {self.locate_stride}")


class AtomModel(nn.Module):
    """A grounder: `encode(scene) -> dict` once per observation, `decode_logits(enc, rows)` for
    every atom row; calibrated logits are logit / temperature + bias of the row's predicate
    (Platt scaling, buffers fitted after training)."""

    def patch_tokens(self, scene: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(stem features, patch tokens (B, C * (S/patch)^2, d) with their image and, with depth, world
        positions added, early features, the stem's input) of a scene's cameras (`self.stem`,
        `self.patch_position`, `self.point_position`)."""
        c = self.config
        x = scene["rgb"]
        if c.depth:
            x = torch.cat([x, scene["depth"], scene["xyz"]], dim=2)
        B = x.shape[0]
        features, tokens, early = self.stem(x)
        tokens = tokens + self.patch_position.flatten(0, 1)[None]
        if c.depth:
            points, _ = pool_points(scene["xyz"], c.patch)
            tokens = tokens + self.point_position(fourier(points.permute(0, 1, 3, 4, 2).reshape(B, -1, 3)))
        return features, tokens, early, x

    def init_locator(self, d: int) -> None:
        """The `locate` head's layers at width `d`: attention query and key, the stem's fine features
        (depth at stride 2), a position without depth (`where`) and the position's embedding (`place`)."""
        c = self.config
        self.query = nn.Linear(d, d)
        self.key = nn.Conv2d(d, d, 1)
        self.fine = nn.Conv2d(32, d, 1) if c.depth and c.locate_stride == 2 else None
        self.where = None if c.depth else nn.Linear(d, 3)
        self.place = nn.Linear(FOURIER + 3, d)

    def init_calibration(self, predicates: int) -> None:
        self.register_buffer("temperature", torch.ones(predicates))
        self.register_buffer("bias", torch.zeros(predicates))

    def decode(self, enc: dict, rows: torch.Tensor) -> torch.Tensor:
        """rows (B, A, 3) (predicate, slot, slot; -1 = none; predicate -1 = padding) -> logits (B, A)."""
        p = rows[..., 0].clamp_min(0)
        return self.decode_logits(enc, rows) / self.temperature[p] + self.bias[p]

    def forward(self, scene: dict, rows: torch.Tensor, extras: bool = False):
        """(logits, positions or None); with `extras`, also the encoding (its "attention": each
        object's soft segmentation over the cameras' S/`locate_stride` cells, what mask supervision trains)."""
        enc = self.encode(scene)
        enc["ee"] = scene["ee"]
        out = (self.decode(enc, rows), enc.get("position"))
        return (*out, enc) if extras else out
