"""OOTAMP: a vision transformer over the scene's patch tokens plus one token per object reference
image (every reference token sharing one position embedding, as SORNet), and an MLP decoder over
the argument embeddings concatenated with a linearly projected one-hot predicate.

Beyond the thesis (each a config switch, for the ablation):
- `depth`: depth and the lifted world points as input channels, patch tokens positioned by
  Fourier features of their world points (calibration makes cameras comparable);
- several cameras fused in one token sequence (`cameras`);
- one forward pass decodes every atom of an observation (the thesis: one pass per atom);
- `locate`: each object's 3D position, from a soft segmentation over every camera's pixels
  lifted by depth (`encoders.locate`; regressed from its token without depth), supervised by
  where the object is (and, in training, the segmentation by the object's pixels: masks are
  labels, never inputs), and fed to the decoder as pairwise geometry;
- `converse`: right(a, b) is read as left(b, a) and behind(a, b) as front(b, a): consistent by
  construction;
- per-predicate calibration (logit / `temperature` + `bias`, Platt scaling), fitted on held-out
  validation data after training (balanced training inflates rare predicates: the bias undoes it).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from grounding.atoms import predicates
from grounding.encoders import (FOURIER, GEOMETRY, AtomModel, SceneConfig, PixelStem, ReferenceEncoder, fourier, gather_slots, locate_objects,
                                pair_geometry)



@dataclass(frozen=True)
class OOTAMPConfig(SceneConfig):
    layers: int = 3
    heads: int = 4
    patch: int = 8                         # pixels per patch token side
    dropout: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        if self.size % self.patch:
            raise ValueError(f"size {self.size} must be a multiple of patch {self.patch}")
        if self.dim % self.heads:
            raise ValueError(f"dim {self.dim} must be a multiple of heads {self.heads}")


class OOTAMP(AtomModel):
    """forward(scene batch (`grounding.inputs`), rows (B, A, 3)) -> logits (B, A) and, with
    `locate`, each object's position (B, N, 3)."""

    def __init__(self, config: OOTAMPConfig = OOTAMPConfig()):
        super().__init__()
        c = self.config = config
        d = c.dim
        self.stem = PixelStem(3 + (4 if c.depth else 0), d, c.patch)
        self.references = ReferenceEncoder(d)
        self.reference_position = nn.Parameter(torch.zeros(d))        # one, shared by every reference
        per_camera = (c.size // c.patch) ** 2
        self.patch_position = nn.Parameter(torch.randn(len(c.cameras), per_camera, d) * 0.02)
        self.point_position = nn.Linear(FOURIER, d) if c.depth else None
        self.robot = nn.Sequential(nn.Linear(8 + FOURIER, d), nn.GELU(), nn.Linear(d, d))
        layer = nn.TransformerEncoderLayer(d, c.heads, 4 * d, c.dropout, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, c.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        if c.locate:
            self.init_locator(d)
        geometry = GEOMETRY if c.locate else 0
        self.predicate = nn.Linear(len(predicates()), d, bias=False)  # a linearly projected one-hot
        self.decoder = nn.Sequential(nn.Linear(4 * d + geometry, 2 * d), nn.GELU(), nn.Linear(2 * d, d), nn.GELU(),
                                     nn.Linear(d, 1))
        self.init_calibration(len(predicates()))

    def encode(self, scene: dict) -> dict:
        """Everything the decoder reads: robot token (B, d), object tokens (B, N, d), positions."""
        c = self.config
        features, tokens, early, x = self.patch_tokens(scene)
        B = x.shape[0]
        N = scene["references"].shape[1]
        refs = self.references(scene["references"]) + self.reference_position
        absent = torch.arange(N, device=x.device)[None] >= scene["count"][:, None]
        robot = self.robot(torch.cat([scene["robot"], fourier(scene["ee"])], -1))
        seq = torch.cat([robot[:, None], refs, tokens], dim=1)
        pad = torch.cat([torch.zeros(B, 1, dtype=torch.bool, device=x.device), absent,
                         torch.zeros(B, tokens.shape[1], dtype=torch.bool, device=x.device)], dim=1)
        out = self.norm(self.encoder(seq, src_key_padding_mask=pad))
        enc = {"robot": out[:, 0], "objects": out[:, 1:1 + N], "absent": absent, "features": features, "early": early}
        if c.locate:
            if c.depth:
                pos, spread, enc["attention"] = locate_objects(self, enc["objects"], features, early, scene["xyz"],
                                                               c.locate_stride, c.locate_window)
            else:
                pos = self.where(enc["objects"])
                spread = torch.zeros_like(pos)
            enc.update(position=pos, spread=spread)
            enc["objects"] = enc["objects"] + self.place(torch.cat([fourier(pos), 10 * spread], -1))
        return enc

    def decode_logits(self, enc: dict, rows: torch.Tensor) -> torch.Tensor:
        A = rows.shape[1]
        pred, a, b = rows.unbind(-1)
        onehot = nn.functional.one_hot(pred.clamp_min(0), len(predicates())).float()
        parts = [self.predicate(onehot), enc["robot"][:, None].expand(-1, A, -1), gather_slots(enc["objects"], a),
                 gather_slots(enc["objects"], b)]
        if self.config.locate:
            parts.append(pair_geometry(enc, a, b))
        return self.decoder(torch.cat(parts, -1))[..., 0]
