"""`KeypointNet`: the learned action-conditioned keypoint policy (issue 10).

    net = KeypointNet(PolicyConfig())
    out = net(scene, action, step)     # scene: `grounding.inputs` batch whose objects are the action's arguments

The scene is encoded by a grounding model's `encode` (OOTAMP or PerTAMP, `encoder`) with the
action's arguments (1 or 2; `count` says which) as the only object slots, or, `whole_scene`, with
every object of the scene that a reference names as slots and `scene["arguments"]` (B, 2) saying
which slots the action's arguments are (-1: none): the other objects tell the encoder which one
each argument is (a target among look-alikes), as they tell the grounder (docs/policy/locator_errors.md). A head reads
[projected one-hot action, projected one-hot step (`step_input`), robot token, argument tokens
(zero for a missing second argument), their located positions relative to the hand
(`encoders.pair_geometry`), fourier(ee), gripper opening] and predicts:

- translation: `regress` (the thesis's baseline) an MLP regresses world xyz; `anchored` (default)
  a softmax over anchors {argument 1's located position, argument 2's, the current ee, a pixel
  point: the head's query attending over the stem's pixel features lifted by depth
  (`encoders.locate_objects` at the encoder's `locate_stride`, a heat map over every camera)}
  plus a bounded offset (`offset` * tanh);
  missing anchors are masked out;
- rotation: 6D (two columns, Gram-Schmidt) -> rotation matrix (the quaternion is taken on the
  way out, `sim.keypoint.matrix_to_quaternion`);
- gripper-open logit and done logit;
- with `hypotheses` K > 1, K (offset, rotation) pairs and a choice logit each (multiple-choice
  learning: training fits each hypothesis by its responsibility for the label, a soft
  winner-takes-all, `policy.train.hypothesis_terms`), the keypoint being the
  chosen one's. One regressed answer to a label with two modes lands between them: pour's cup is
  tilted from one side of the target or the other, as the arm can reach, and a keypoint between
  the sides pours on the table.

Inputs are only what the robot has (images, calibration, joint state, the arguments' reference
images, the step); masks and poses only supervise training (`policy.train`).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from common.checkpoints import CheckpointError
from grounding.encoders import FOURIER, GEOMETRY, fourier, gather_slots, locate_objects, pair_geometry, pool_points

ENCODERS = ("ootamp", "pertamp")
TRANSLATIONS = ("anchored", "regress")
ARGUMENTS = 2            # argument slots a policy sees (the frame cache keeps the first two)
ANCHORS = ("argument 1", "argument 2", "ee", "pixel")
DECODER_ONLY = {"ootamp": ("predicate", "decoder", "temperature", "bias"),
                "pertamp": ("atom_query", "decoder", "head", "temperature", "bias")}
"""Parts of a grounder that only its atom decoder uses: dropped from the policy's encoder."""


def actions() -> tuple[str, ...]:
    """The action names the policy knows (sorted, `planner.vocabulary.action_id` order)."""
    from planner.vocabulary import vocabulary
    return vocabulary()[2]


@dataclass(frozen=True)
class PolicyConfig:
    encoder: str = "ootamp"
    encoder_config: str = "{}"           # the encoder's config as JSON (a dict is accepted and normalised)
    translation: str = "anchored"
    step_input: bool = True
    max_steps: int = 16                  # step one-hot size (later steps share the last)
    dim: int = 128                       # head width
    offset: float = 0.3                  # bound (m) of the anchored translation's learned offset
    hypotheses: int = 1                  # (offset, rotation) hypotheses with a choice logit each
    whole_scene: bool = False            # every object a slot, scene["arguments"] naming the action's
    heading_offset: bool = False         # anchored: a second bounded offset in the hand's heading frame
    pair_frame: bool = False             # anchored: an offset and rotation columns also in the arguments' pair frame
    object_frames: bool = False          # anchored: and in each argument's own frame (its yaw, read from its token)

    def __post_init__(self):
        cfg = self.encoder_config
        if isinstance(cfg, str):
            try:
                cfg = json.loads(cfg)
            except json.JSONDecodeError as err:
                raise ValueError(f"PolicyConfig.encoder_config: not JSON: {err}") from None
        if not isinstance(cfg, dict):
            raise ValueError(f"PolicyConfig.encoder_config: a JSON object, got {cfg!r}")
        object.__setattr__(self, "encoder_config", json.dumps(cfg, sort_keys=True))
        if self.encoder not in ENCODERS:
            raise ValueError(f"PolicyConfig.encoder: one of {', '.join(ENCODERS)}, got {self.encoder!r}")
        if self.translation not in TRANSLATIONS:
            raise ValueError(f"PolicyConfig.translation: one of {', '.join(TRANSLATIONS)}, got {self.translation!r}")
        for name in ("max_steps", "dim", "hypotheses"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"PolicyConfig.{name}: a positive integer, got {v!r}")
        for name in ("heading_offset", "pair_frame", "object_frames"):
            if getattr(self, name) and self.translation != "anchored":
                raise ValueError(f"PolicyConfig.{name}: only for the anchored translation")
        if not self.offset > 0:
            raise ValueError(f"PolicyConfig.offset: positive metres, got {self.offset!r}")

    @property
    def encoder_options(self) -> dict:
        return json.loads(self.encoder_config)

    def to_dict(self) -> dict:
        return {**asdict(self), "encoder_config": self.encoder_options}

    @classmethod
    def from_dict(cls, data: dict) -> "PolicyConfig":
        return cls(**data)


def gram_schmidt(v: torch.Tensor) -> torch.Tensor:
    """(..., 6) two column vectors -> (..., 3, 3) rotation matrix (columns x, y, z)."""
    a, b = v[..., :3], v[..., 3:]
    x = F.normalize(a, dim=-1, eps=1e-6)
    y = F.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1, eps=1e-6)
    return torch.stack([x, y, torch.linalg.cross(x, y)], dim=-1)


def rotation_error_deg(R: torch.Tensor, R_target: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) x 2 -> (...) geodesic angle between them, degrees."""
    cos = ((R.transpose(-1, -2) @ R_target).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.acos(cos.clamp(-1.0, 1.0)))


class KeypointNet(nn.Module):
    """forward(scene, action (B,) ids, step (B,)) -> {"position" (B, 3), "rotation" (B, 3, 3),
    "gripper" (B,) and "done" (B,) logits, "encoding" (the encoder's, for its auxiliary losses) and,
    anchored, "anchors" (B, 4) weights (`ANCHORS` order) with their points "anchor_points" (B, 4, 3)
    and which are there "anchor_present" (B, 4), "heat" (B, C, S/stride, S/stride) and the
    world points of its cells "cells" (B, C, S/stride, S/stride, 3) with "cells_valid" (B, C, S/stride,
    S/stride) (what `policy.train.heat_loss` supervises the heat map with); with K > 1 hypotheses
    also "positions" (B, K, 3), "rotations" (B, K, 3, 3) and "choice" (B, K) logits, "position" and
    "rotation" being the most likely one's}."""

    def __init__(self, config: PolicyConfig = PolicyConfig()):
        super().__init__()
        from grounding.models import build_model
        self.encoder = build_model(config.encoder, config.encoder_options)
        for name in DECODER_ONLY[config.encoder]:
            delattr(self.encoder, name)
        self.config = c = replace(config, encoder_config=json.dumps(asdict(self.encoder.config)))
        e, d = self.encoder.config.dim, c.dim
        self.action = nn.Linear(len(actions()), d, bias=False)          # a linearly projected one-hot
        self.step = nn.Linear(c.max_steps, d, bias=False) if c.step_input else None
        width = d * (2 if c.step_input else 1) + 3 * e + GEOMETRY + FOURIER + 1
        self.trunk = nn.Sequential(nn.Linear(width, 2 * d), nn.GELU(), nn.Linear(2 * d, d), nn.GELU())
        K = c.hypotheses
        self.rotation = nn.Linear(d, 6 * K)
        self.choice = nn.Linear(d, K) if K > 1 else None
        self.gripper = nn.Linear(d, 1)
        self.done = nn.Linear(d, 1)
        self.pair = self.yaw = self.frames = None
        if c.translation == "regress":
            self.translation = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, 3 * K))
        else:
            self.anchor = nn.Linear(d, len(ANCHORS))
            self.offset = nn.Linear(d, 3 * K)
            self.pixel = PixelLocator(d, e, self.stride)
            self.heading = nn.Linear(d, 3 * K) if c.heading_offset else None
            if self.heading is not None:
                nn.init.zeros_(self.heading.weight), nn.init.zeros_(self.heading.bias)
            self.pair = nn.Linear(d, 9 * K) if c.pair_frame else None       # per hypothesis: offset (3), rotation columns (6)
            if self.pair is not None:
                nn.init.zeros_(self.pair.weight), nn.init.zeros_(self.pair.bias)
            if c.object_frames:
                self.yaw = nn.Linear(e, 2)                    # an argument's yaw (cos, sin) from its token
                self.frames = nn.Linear(d, 2 * 9 * K)         # per argument and hypothesis: offset, rotation columns
                nn.init.zeros_(self.frames.weight), nn.init.zeros_(self.frames.bias)

    @property
    def stride(self) -> int:
        """Pixels of the heat map's cells: the encoder's `locate_stride`."""
        return getattr(self.encoder.config, "locate_stride", 4)

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.encoder.config.cameras)

    @property
    def size(self) -> int:
        return self.encoder.config.size

    def forward(self, scene: dict, action: torch.Tensor, step: torch.Tensor, located: torch.Tensor | None = None) -> dict:
        """`located` (B, N, 3): where the arguments are, from another model (a grounder's `locate`),
        in place of the encoder's own positions (anchors and pair geometry alike); a row of NaN keeps
        the encoder's own (training gives some actions the true positions: `TrainConfig.precise_anchors`)."""
        c = self.config
        B = action.shape[0]
        N = scene["references"].shape[1]
        dev = action.device
        if c.whole_scene:
            slots = scene.get("arguments")
            if slots is None or slots.shape != (B, ARGUMENTS):
                raise ValueError(f"a whole-scene policy needs scene['arguments'] ({B}, {ARGUMENTS}): which object "
                                 f"slots the action's arguments are")
            if ((slots >= scene["count"][:, None]) | (slots[:, 0] < 0)[:, None]).any():
                raise ValueError("scene['arguments']: a first argument in every row, each one of the scene's objects")
        elif not 1 <= N <= ARGUMENTS:
            raise ValueError(f"the policy takes 1 or {ARGUMENTS} argument slots, got {N}")
        else:
            slots = torch.arange(ARGUMENTS, device=dev)[None].expand(B, -1)
            slots = torch.where(slots < scene["count"][:, None], slots, -1)            # (B, 2), -1: missing
        enc = self.encoder.encode(scene)
        enc["ee"] = scene["ee"]
        a, b = slots[:, :1], slots[:, 1:]
        objects = enc["objects"]
        geo = dict(enc)
        if located is not None:
            if "position" not in enc or located.shape != enc["position"].shape:
                raise ValueError(f"located: the arguments' positions {tuple(enc.get('position', objects[..., :3]).shape)}, "
                                 f"got {tuple(located.shape)}")
            located = located.to(enc["position"])
            geo["position"] = torch.where(torch.isnan(located), enc["position"], located)
        if "position" in enc:
            located = slots >= 0
        else:                           # an encoder without `locate`: no located anchors
            geo.update(position=objects.new_zeros(B, N, 3), spread=objects.new_zeros(B, N, 3))
            located = torch.zeros(B, ARGUMENTS, dtype=torch.bool, device=dev)
        parts = [self.action(F.one_hot(action, len(actions())).float())]
        if self.step is not None:
            parts.append(self.step(F.one_hot(step.clamp(0, c.max_steps - 1), c.max_steps).float()))
        parts += [enc["robot"], gather_slots(objects, a)[:, 0], gather_slots(objects, b)[:, 0],
                  pair_geometry(geo, a, b)[:, 0], fourier(scene["ee"]), 10 * scene["robot"][:, 7:8]]
        h = self.trunk(torch.cat(parts, -1))
        K = c.hypotheses
        columns = self.rotation(h).unflatten(-1, (K, 6))
        framed = []                         # (frame (B, 3, 3), zero where undefined; (B, K, 9) offset and columns in it)
        if self.pair is not None:
            frame, has = pair_frame(gather_slots(geo["position"], a)[:, 0], gather_slots(geo["position"], b)[:, 0])
            has = has * (b[:, 0] >= 0)      # no second argument (or on top of it): no pair terms
            framed.append((frame * has[:, None, None], self.pair(h).unflatten(-1, (K, 9))))
        out = {}
        if self.yaw is not None:
            yaw = self.yaw(objects)                                                      # (B, N, 2)
            out["yaw"] = yaw
            local = self.frames(h).unflatten(-1, (2, K, 9))
            for k, slot in enumerate((a, b)):
                frame = yaw_frame(gather_slots(yaw, slot)[:, 0]) * (slot >= 0).to(yaw)[:, :, None]
                framed.append((frame, local[:, k]))
        for frame, local in framed:
            columns = columns + torch.cat([local[..., 3:6] @ frame.transpose(-1, -2),
                                           local[..., 6:9] @ frame.transpose(-1, -2)], -1)
        rotations = gram_schmidt(columns)                                                # (B, K, 3, 3)
        out.update(gripper=self.gripper(h)[:, 0], done=self.done(h)[:, 0], encoding=enc)
        if c.translation == "regress":
            return self._choose(out, self.translation(h).unflatten(-1, (K, 3)), rotations, h)
        pixel, _, heat = locate_objects(self.pixel, h[:, None], enc["features"], enc["early"], scene["xyz"], self.stride,
                                        getattr(self.encoder.config, "locate_window", 0.0))
        seen = torch.isfinite(pixel[:, 0]).all(-1)           # no depth return anywhere: no pixel anchor
        pixel = torch.where(seen[:, None, None], pixel, 0.0)
        anchors = torch.cat([gather_slots(geo["position"], slots), scene["ee"][:, None], pixel], 1)   # (B, 4, 3)
        present = torch.cat([located, torch.ones(B, 1, dtype=torch.bool, device=dev), seen[:, None]], 1)
        w = self.anchor(h).masked_fill(~present, float("-inf")).softmax(-1)
        positions = (w[..., None] * anchors).sum(1)[:, None] + c.offset * torch.tanh(self.offset(h).unflatten(-1, (K, 3)))
        if self.heading is not None:
            if "ee_rotation" not in scene:
                raise ValueError("a policy with a heading offset needs scene['ee_rotation'] (B, 3, 3): the hand's rotation")
            local = c.offset * torch.tanh(self.heading(h).unflatten(-1, (K, 3)))               # (B, K, 3)
            positions = positions + local @ heading_frame(scene["ee_rotation"].to(h)).transpose(-1, -2)
        for frame, local in framed:
            positions = positions + (c.offset * torch.tanh(local[..., :3])) @ frame.transpose(-1, -2)
        out["anchors"], out["anchor_points"], out["anchor_present"] = w, anchors, present
        out["heat"] = heat[:, 0]                              # (B, C, S/stride, S/stride)
        cells, valid = pool_points(scene["xyz"], self.stride)
        out["cells"], out["cells_valid"] = cells.permute(0, 1, 3, 4, 2), valid
        return self._choose(out, positions, rotations, h)

    def _choose(self, out: dict, positions: torch.Tensor, rotations: torch.Tensor, h: torch.Tensor) -> dict:
        """"position" and "rotation" of the most likely hypothesis (the only one when K = 1)."""
        if self.choice is None:
            out["position"], out["rotation"] = positions[:, 0], rotations[:, 0]
            return out
        choice = self.choice(h)
        best = choice.argmax(-1)
        rows = torch.arange(len(best), device=best.device)
        out.update(positions=positions, rotations=rotations, choice=choice,
                   position=positions[rows, best], rotation=rotations[rows, best])
        return out


def extend_head(net: KeypointNet, hypotheses: int | None = None, heading_offset: bool | None = None,
                seed: int = 0, noise: float = 0.05, pair_frame: bool | None = None,
                object_frames: bool | None = None) -> KeypointNet:
    """A copy of `net` with a larger head, what fine-tuning a trained policy into it starts from:
    `hypotheses` K (more than its own): each new hypothesis a copy of the last one's head rows, its
    offset and rotation weights perturbed (`noise` of each row's scale, seeded) so that training can
    pull the copies apart, and a fresh choice head; `heading_offset`: the offset in the hand's heading
    frame added, zero to start with (the copy predicts what `net` does); `pair_frame`: likewise the
    offset and rotation columns in the arguments' pair frame; `object_frames`: in each argument's own
    frame (its yaw head fresh, trained by `policy.train`'s yaw loss). Every other weight as `net`'s."""
    c = net.config
    k, K = c.hypotheses, c.hypotheses if hypotheses is None else hypotheses
    if K < k:
        raise ValueError(f"extend_head: at least the net's {k} hypotheses, got {K}")
    heading = c.heading_offset if heading_offset is None else heading_offset
    if c.heading_offset and not heading:
        raise ValueError("extend_head: the net has a heading offset; it can only be kept")
    pair = c.pair_frame if pair_frame is None else pair_frame
    if c.pair_frame and not pair:
        raise ValueError("extend_head: the net has a pair frame; it can only be kept")
    objects = c.object_frames if object_frames is None else object_frames
    if c.object_frames and not objects:
        raise ValueError("extend_head: the net has object frames; they can only be kept")
    with torch.random.fork_rng():
        torch.manual_seed(seed)                       # a fresh layer's start (the yaw head) is seeded
        wide = KeypointNet(replace(c, hypotheses=K, heading_offset=heading, pair_frame=pair, object_frames=objects))
    state = wide.state_dict()
    gen = torch.Generator().manual_seed(seed)
    rows = {"rotation": 6, "offset": 3, "translation.2": 3, "heading": 3, "pair": 9}     # rows per hypothesis of each head layer
    if K != k and c.object_frames:
        raise ValueError("extend_head: more hypotheses for a net with object frames is not supported")
    for name, value in net.state_dict().items():
        layer = name.rsplit(".", 1)[0]
        if layer not in rows or K == k:
            state[name] = value
            continue
        per = rows[layer]
        last = value[(k - 1) * per:k * per]
        copies = [value]
        for _ in range(K - k):
            scale = last.abs().mean(-1, keepdim=True) if last.dim() > 1 else last.abs().mean()
            copies.append(last + noise * scale * torch.randn(last.shape, generator=gen))
        state[name] = torch.cat(copies, 0)
    wide.load_state_dict(state)
    return wide.to(next(net.parameters()).device).train(net.training)


def horizontal_frame(u: torch.Tensor) -> torch.Tensor:
    """(B, 2) a unit direction across the table -> (B, 3, 3) the frame whose x is it, y it turned a
    quarter about the vertical, z the vertical (columns x, y, z)."""
    zero = torch.zeros_like(u[:, 0])
    one = torch.ones_like(zero)
    return torch.stack([torch.stack([u[:, 0], u[:, 1], zero], -1), torch.stack([-u[:, 1], u[:, 0], zero], -1),
                        torch.stack([zero, zero, one], -1)], -1)


def heading_frame(rotation: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) hand rotations -> (B, 3, 3) the hand's heading frame: x the horizontal direction of
    the hand's y axis (across its fingers; zero where that axis is vertical), y that turned a
    quarter about the vertical, z the vertical. Pour's first keypoint lies 6.1 cm along +-x of it
    from the target, whichever way the held cup faces."""
    return horizontal_frame(F.normalize(rotation[:, :2, 1], dim=-1, eps=1e-6))


def pair_frame(a: torch.Tensor, b: torch.Tensor, eps: float = 0.01) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 3) the first and second arguments' positions -> ((B, 3, 3) their pair frame: x the
    horizontal direction from the second to the first (`horizontal_frame`); (B,) whether it is
    defined: the two at least `eps` m apart across the table). A slide's start lies along +x of it
    from the block, the fingers across it (sim.expert._slide_on)."""
    d = (a - b)[:, :2]
    n = d.norm(dim=-1, keepdim=True)
    has = n[:, 0] >= eps
    u = torch.where(has[:, None], d / n.clamp_min(eps), torch.tensor([1.0, 0.0], device=a.device, dtype=a.dtype))
    return horizontal_frame(u), has.to(a.dtype)


def yaw_frame(yaw: torch.Tensor) -> torch.Tensor:
    """(B, 2) an object's yaw as an unnormalised (cos, sin) -> (B, 3, 3) its frame turned by it about
    the vertical (`horizontal_frame`; x the object's own x axis: a drawer's opening axis)."""
    return horizontal_frame(F.normalize(yaw, dim=-1, eps=1e-6))


class PixelLocator(nn.Module):
    """The head's query, and keys over the stem's maps, as `encoders.locate_objects` reads them."""

    def __init__(self, dim: int, encoder_dim: int, stride: int):
        super().__init__()
        self.query = nn.Linear(dim, encoder_dim)
        self.key = nn.Conv2d(encoder_dim, encoder_dim, 1)
        self.fine = nn.Conv2d(32, encoder_dim, 1) if stride == 2 else None      # PixelStem's S/2 map: 32 channels


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


FORMAT = "tampil-policy"


HEAD_EXTENSIONS = ("hypotheses", "heading_offset", "pair_frame", "object_frames")
"""Policy config fields a fine-tune (`--init`) may set, to extend the checkpoint's head (`extend_head`)."""


def save_checkpoint(path: str | Path, net: KeypointNet, train=None,
                    extra: dict | None = None) -> None:
    """Atomically write `net` with its config (+ the training config and `extra`) as metadata."""
    from common import checkpoints
    checkpoints.write(path, net.state_dict(), {"format": FORMAT, "config": json.dumps(net.config.to_dict()),
                                              "train": json.dumps(asdict(train) if train else {}),
                                              "extra": json.dumps(extra or {})})


def load_checkpoint(path: str | Path, device: str = "cpu") -> tuple[KeypointNet, dict]:
    """(net in eval mode, {"train": its training config, **extra}); CheckpointError naming the file
    when it is missing, damaged, or not a policy checkpoint."""
    from common import checkpoints
    state, meta = checkpoints.read(path, device, "policy checkpoint")
    if meta.get("format") == "tampil-grounder":
        raise CheckpointError(f"{path}: a grounding checkpoint (python -m grounding.train), not a tampil policy "
                           f"checkpoint (python -m policy.train)")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a tampil policy checkpoint (metadata {sorted(meta)})")
    try:
        net = KeypointNet(PolicyConfig.from_dict(json.loads(meta["config"])))
        net.load_state_dict(state)
        info = {"train": json.loads(meta.get("train", "{}")), **json.loads(meta.get("extra", "{}"))}
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{path}: its weights or config do not make a policy: {err}") from None
    return net.to(device).eval(), info
