"""PerTAMP: a Perceiver encoder over the RGB-D patch tokens giving a latent set, a second Perceiver
over those latents + one token per object reference image + the predicate tokens, and a
cross-attention decoder with a linear head (the thesis's second grounder, a sibling of OOTAMP).

    patches (C * (S/patch)^2 tokens) --cross--> latents (`latents`) --self x `layers`--> scene latents
    [scene latents, references, robot, predicates] --cross to patches--> --self x `layers`--> encoded set
    atom rows (predicate token, argument tokens, geometry) --cross to the encoded set x `decoder`--> linear head

The second Perceiver's latent array is the scene latents, the reference tokens (all sharing one
position embedding, as SORNet and OOTAMP), a robot token and one token per predicate; like the
first it reads the patch tokens through a cross-attention (so each reference looks at the pixels
directly, not only through the latent bottleneck) and then self-attends, absent object slots
(past `count`) masked out as keys everywhere. The thesis runs one pass per atom with the
predicate token in the encoder; here every predicate's token is in the encoded set and each atom
row is a decoder query: its (contextualised) predicate token, its argument object tokens
(zero-filled where missing), the robot token and, with `locate`, the pairwise geometry,
projected to one query that cross-attends to the encoded set. Queries do not attend to each other,
so every atom of an observation is decoded from one encoding, independently of the others.

Switches, as OOTAMP (each a config field, for the ablation):
- `depth`: depth and the lifted world points as input channels, patch tokens positioned by
  Fourier features of their world points (besides a learned per-camera patch embedding);
- several cameras' patches in one byte array (`cameras`);
- `locate`: each object's 3D position by `encoders.locate` over every camera's lifted pixels
  (regressed from its token without depth), supervised by where the object is (and, with
  depth, its soft segmentation by the object's pixels: `forward(..., extras=True)` returns the
  encoding with its "attention", as OOTAMP's), added to its token and fed to the decoder as
  pairwise geometry exactly as OOTAMP;
- `converse`: right(a, b) read as left(b, a), behind(a, b) as front(b, a) (the rows carry it);
- per-predicate calibration (logit / `temperature` + `bias`, buffers), fitted after training.

Cost at the defaults (4 cameras x 64 px, dim 64, 32 latents, 2 self-attention layers per
Perceiver, 1 decoder block): 405,953 parameters (OOTAMP's defaults: 344,577). A forward +
backward of a batch of 16 observations, `torch.set_num_threads(1)`, median of 10 steps on a
shared 2-core CPU (torch 2.13): 0.17-0.21 s with 3 objects (58 atom rows each), 0.21 s with 5
(166 rows); OOTAMP in the same runs: 0.25-0.29 s.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from grounding.atoms import predicates
from grounding.encoders import (FOURIER, GEOMETRY, AtomModel, SceneConfig, PixelStem, ReferenceEncoder, fourier, gather_slots, locate_objects,
                                pair_geometry)



@dataclass(frozen=True)
class PerTAMPConfig(SceneConfig):
    latents: int = 32                      # the first Perceiver's latent array
    layers: int = 2                        # self-attention layers of each Perceiver
    heads: int = 4
    patch: int = 8                         # pixels per patch token side
    mlp: int = 2                           # MLP hidden width / dim in every block
    decoder: int = 1                       # cross-attention blocks of the decoder
    dropout: float = 0.0

    def __post_init__(self):
        if isinstance(self.cameras, str):
            raise ValueError(f"cameras must be a sequence of camera names, not the string {self.cameras!r}")
        object.__setattr__(self, "cameras", tuple(self.cameras))
        super().__post_init__()
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras repeat: {self.cameras}")
        for name in ("size", "dim", "latents", "layers", "heads", "patch", "mlp", "decoder"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.patch % 4:
            raise ValueError(f"patch {self.patch} must be a multiple of 4 (the pixel stem's stride)")
        if self.size % self.patch:
            raise ValueError(f"size {self.size} must be a multiple of patch {self.patch}")
        if self.dim % self.heads:
            raise ValueError(f"dim {self.dim} must be a multiple of heads {self.heads}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


class CrossAttention(nn.Module):
    """A Perceiver cross-attention block: LayerNorm'd queries attend to LayerNorm'd inputs, then an
    MLP, each with a residual. forward(queries (B, Q, d), inputs (B, K, d), mask (B, K) True =
    ignore) -> (B, Q, d)."""

    def __init__(self, dim: int, heads: int, mlp: int = 2, dropout: float = 0.0):
        super().__init__()
        self.query_norm = nn.LayerNorm(dim)
        self.input_norm = nn.LayerNorm(dim)
        self.attention = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.mlp_norm = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp * dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(mlp * dim, dim),
                                 nn.Dropout(dropout))

    def forward(self, queries: torch.Tensor, inputs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        kv = self.input_norm(inputs)
        attended, _ = self.attention(self.query_norm(queries), kv, kv, key_padding_mask=mask, need_weights=False)
        x = queries + attended
        return x + self.mlp(self.mlp_norm(x))


class Perceiver(nn.Module):
    """One cross-attention of a latent array to an input array, then self-attention layers over
    the latent array. forward(latents (B, L, d), inputs (B, K, d), latent mask (B, L), input mask
    (B, K)) -> (B, L, d); masked latents are never attended to (their own outputs are meaningless)."""

    def __init__(self, dim: int, heads: int, layers: int, mlp: int, dropout: float):
        super().__init__()
        self.cross = CrossAttention(dim, heads, mlp, dropout)
        layer = nn.TransformerEncoderLayer(dim, heads, mlp * dim, dropout, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.self_attention = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)

    def forward(self, latents, inputs, latent_mask=None, input_mask=None):
        x = self.cross(latents, inputs, input_mask)
        return self.norm(self.self_attention(x, src_key_padding_mask=latent_mask))


class PerTAMP(AtomModel):
    """forward(scene batch (`grounding.inputs`), rows (B, A, 3)) -> logits (B, A) and, with
    `locate`, each object's position (B, N, 3); as `OOTAMP.forward`."""

    def __init__(self, config: PerTAMPConfig = PerTAMPConfig()):
        super().__init__()
        c = self.config = config
        d = c.dim
        P = len(predicates())
        self.stem = PixelStem(3 + (4 if c.depth else 0), d, c.patch)
        per_camera = (c.size // c.patch) ** 2
        self.patch_position = nn.Parameter(torch.randn(len(c.cameras), per_camera, d) * 0.02)
        self.point_position = nn.Linear(FOURIER, d) if c.depth else None
        self.latents = nn.Parameter(torch.randn(c.latents, d) * 0.02)
        self.scene_encoder = Perceiver(d, c.heads, c.layers, c.mlp, c.dropout)
        self.references = ReferenceEncoder(d)
        self.reference_position = nn.Parameter(torch.zeros(d))        # one, shared by every reference
        self.robot = nn.Sequential(nn.Linear(8 + FOURIER, d), nn.GELU(), nn.Linear(d, d))
        self.predicate = nn.Embedding(P, d)                            # the predicate tokens
        self.object_encoder = Perceiver(d, c.heads, c.layers, c.mlp, c.dropout)
        if c.locate:
            self.init_locator(d)
        self.atom_query = nn.Linear(4 * d + (GEOMETRY if c.locate else 0), d)
        self.decoder = nn.ModuleList(CrossAttention(d, c.heads, c.mlp, c.dropout) for _ in range(c.decoder))
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 1))
        self.init_calibration(P)

    def encode(self, scene: dict) -> dict:
        """The encoded set (B, L + N + 1 + P, d) and its mask, the object, robot and predicate
        tokens in it, and with `locate` each object's position and spread (and, with depth, its
        soft segmentation `attention`)."""
        c = self.config
        x = scene["rgb"]
        if x.shape[1] != len(c.cameras) or x.shape[-1] != c.size or x.shape[-2] != c.size:
            raise ValueError(f"scene images {tuple(x.shape[1:])} do not fit the model's {len(c.cameras)} cameras "
                             f"at {c.size} px")
        features, patches, early, x = self.patch_tokens(scene)
        B = x.shape[0]
        latents = self.scene_encoder(self.latents.expand(B, -1, -1), patches)

        N, P, L = scene["references"].shape[1], len(predicates()), c.latents
        refs = self.references(scene["references"]) + self.reference_position
        absent = torch.arange(N, device=x.device)[None] >= scene["count"][:, None]
        robot = self.robot(torch.cat([scene["robot"], fourier(scene["ee"])], -1))
        preds = self.predicate.weight.expand(B, -1, -1)
        array = torch.cat([latents, refs, robot[:, None], preds], dim=1)
        mask = torch.cat([torch.zeros(B, L, dtype=torch.bool, device=x.device), absent,
                          torch.zeros(B, 1 + P, dtype=torch.bool, device=x.device)], dim=1)
        out = self.object_encoder(array, patches, latent_mask=mask)
        objects = out[:, L:L + N]
        enc = {"absent": absent, "mask": mask, "robot": out[:, L + N], "predicates": out[:, L + N + 1:],
               "features": features, "early": early}
        if c.locate:
            if c.depth:
                pos, spread, enc["attention"] = locate_objects(self, objects, features, early, scene["xyz"],
                                                               c.locate_stride, c.locate_window)
            else:
                pos = self.where(objects)
                spread = torch.zeros_like(pos)
            enc.update(position=pos, spread=spread)
            objects = objects + self.place(torch.cat([fourier(pos), 10 * spread], -1))
            out = torch.cat([out[:, :L], objects, out[:, L + N:]], dim=1)
        enc.update(set=out, objects=objects)
        return enc

    def decode_logits(self, enc: dict, rows: torch.Tensor) -> torch.Tensor:
        A = rows.shape[1]
        pred, a, b = rows.unbind(-1)
        parts = [gather_slots(enc["predicates"], pred), enc["robot"][:, None].expand(-1, A, -1),
                 gather_slots(enc["objects"], a), gather_slots(enc["objects"], b)]
        if self.config.locate:
            parts.append(pair_geometry(enc, a, b))
        q = self.atom_query(torch.cat(parts, -1))
        for block in self.decoder:
            q = block(q, enc["set"], enc["mask"])
        return self.head(q)[..., 0]
