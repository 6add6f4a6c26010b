"""python -m policy.train: train the keypoint policy on a frame cache, resumable.

    python -m grounding.train.cache data/demos/train --out data/cache/train-64
    python -m policy.train --data data/cache/train-64 --out runs/policy --minutes 120 \
        [--seed 0] [--resume] [--encoder ootamp|pertamp] [--init-encoder grounding/checkpoints/ootamp.safetensors] \
        [--config '{"translation": "regress"}'] [--threads 1] [--max-steps N]

Samples (`policy_samples`): every observation but an episode's last is (observation, its action,
the action's argument slots, step = the place of its next keypoint in the action) -> that
keypoint, done = 0. The observation where an action ends (the first of the next action: the
arrival at the action's last keypoint; and an episode's last observation, which is that arrival
for its last action) is also (observation, the finished action, its arguments, step = its
keypoint count) -> done = 1, without a keypoint loss. `keypoint_share` of every batch is drawn
from samples at keypoints (what the closed loop sees: every action equally often, so that the two
tasks' handle grasps weigh as much as the six tasks' picks), the rest from all. Training batches
are augmented (`grounding.augment`: colours, camera turns).

Loss: L1 of the translation (m, summed over x y z), squared error of the rotation matrix, BCE of
the gripper and of done, the KL of the pixel anchor's heat map to the cells nearest the keypoint
(`heat_loss`, as RVT-2 supervises its heat maps; the cells' world points come from depth), with
`--anchor-weight` the cross-entropy of the anchor choice to the anchor nearest the keypoint
(`anchor_loss`); a policy of K > 1 hypotheses (`PolicyConfig.hypotheses`) is scored on each by its
responsibility for the label (a soft winner-takes-all, `--hypothesis-temperature`: an error scale
below which they stay one; `hypothesis_relax` of their plain mean, so none is left
untrained) and its choice logits learn the responsibilities (cross-entropy, `choice_weight`;
`hypothesis_terms`), plus the encoder's auxiliary losses on the argument slots (located
position L1 and soft-segmentation cross-entropy, as `grounding.train`: poses and masks are labels,
never inputs). Validation: `val_fraction` of each task's episodes held out
(`grounding.train.held_out_episodes`); every `--eval-every` steps the validation metrics at
keypoint observations (translation error m, rotation error deg, gripper and done accuracy,
loss), a line in OUT/log.csv and an atomic checkpoint (OUT/last.safetensors + OUT/last.opt.pt);
the lowest validation loss is OUT/best.safetensors. `--resume` continues from the last
checkpoint: weights, optimiser, step and random state; `--init` fine-tunes a policy checkpoint
(`--config '{"hypotheses": K, "heading_offset": true, "pair_frame": true, "object_frames": true}'` extends its head, `policy.model.extend_head`). Cosine learning rate over the time budget
(or `--max-steps`). `--init-encoder` starts the encoder from a grounding checkpoint (its model and
config). CPU by default, CUDA when present.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail, publish

from common.training import Run

import ast
import json
import math
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from grounding.inputs import scene_arrays
from grounding.train.augment import augment as augment_scene
from grounding.train.cache import FrameCache, open_caches
from grounding.train.trainer import TrainConfig as GroundingTrainConfig
from grounding.train.trainer import episode_observations, held_out_episodes, mask_targets
from policy.model import (
    DECODER_ONLY,
    HEAD_EXTENSIONS,
    KeypointNet,
    PolicyConfig,
    actions,
    extend_head,
    load_checkpoint,
    rotation_error_deg,
    save_checkpoint,
)
from sim.dataset import DatasetError


@dataclass(frozen=True)
class TrainConfig:
    batch: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    schedule: str = "cosine"            # "cosine" (2% warm-up, to 0 at the end of the budget) or "constant"
    translation_weight: float = 10.0    # L1 (m) summed over x y z
    rotation_weight: float = 1.0        # squared error summed over the rotation matrix's 9 entries
    gripper_weight: float = 1.0         # BCE of gripper open
    done_weight: float = 1.0            # BCE of done
    locate_weight: float = 5.0          # L1 (m) of each argument's located position (0: off)
    mask_weight: float = 0.5            # cross-entropy of each argument's soft segmentation (0: off)
    heat_weight: float = 0.1            # KL of the pixel anchor's heat map to the keypoint's nearest cells (0: off)
    heat_sigma: float = 0.02            # m: width of that target (see `heat_loss`)
    anchor_weight: float = 0.0          # cross-entropy of the anchor choice to the anchor nearest the keypoint (0: off)
    yaw_weight: float = 1.0             # object frames: squared error of each fixture argument's yaw (cos, sin)
    choice_weight: float = 1.0          # K > 1 hypotheses: cross-entropy of the choice to the nearest hypothesis
    hypothesis_relax: float = 0.05      # K > 1: weight of the hypotheses' plain mean error (none left untrained)
    hypothesis_temperature: float = 0.5  # K > 1: error scale of the responsibilities (0.5: 5 cm of L1; 0: nearest only)
    keypoint_share: float = 0.5         # share of each batch drawn from samples at keypoints
    balance_actions: bool = True        # keypoint samples: every action equally often (False: as the data has them)
    augment: bool = True                # colours and camera turns (grounding.augment) on training batches
    precise_anchors: tuple[str, ...] = ()   # actions anchored on their arguments' true positions (+ noise) in
                                        # training, as precise as their refined located positions at inference
                                        # (policy.learned.REFINED_ACTIONS); the others on the encoder's own
    precise_anchor_noise: float = 0.003  # m: normal noise per axis on those true positions
    eval_every: int = 200
    val_observations: int = 512         # validation samples at keypoints (a fixed subset)
    val_fraction: float = 0.05          # held-out share of each task's episodes
    seed: int = 0

    def __post_init__(self):
        GroundingTrainConfig(schedule=self.schedule)       # validates the schedule
        if not 0.0 <= self.keypoint_share <= 1.0:
            raise ValueError(f"TrainConfig.keypoint_share: in [0, 1], got {self.keypoint_share}")
        if self.batch < 1 or self.eval_every < 1:
            raise ValueError("TrainConfig: batch and eval_every must be positive")
        if not self.anchor_weight >= 0:
            raise ValueError(f"TrainConfig.anchor_weight: >= 0, got {self.anchor_weight}")
        if not self.choice_weight >= 0 or not 0.0 <= self.hypothesis_relax < 1.0 or not self.hypothesis_temperature >= 0:
            raise ValueError(f"TrainConfig: choice_weight >= 0, hypothesis_relax in [0, 1) and hypothesis_temperature "
                             f">= 0, got {self.choice_weight}, {self.hypothesis_relax}, {self.hypothesis_temperature}")
        object.__setattr__(self, "precise_anchors", tuple(self.precise_anchors))   # a JSON list reads back
        unknown = [a for a in self.precise_anchors if a not in actions()]
        if unknown or not self.precise_anchor_noise >= 0:
            raise ValueError(f"TrainConfig.precise_anchors: the policy's actions, got {', '.join(unknown)}; "
                             f"precise_anchor_noise >= 0, got {self.precise_anchor_noise}")
        if not self.heat_weight >= 0 or not self.heat_sigma > 0:
            raise ValueError(f"TrainConfig: heat_weight >= 0 and heat_sigma > 0, got {self.heat_weight}, {self.heat_sigma}")

    def lr_at(self, progress: float) -> float:
        return GroundingTrainConfig(lr=self.lr, schedule=self.schedule).lr_at(progress)


@dataclass(frozen=True)
class Samples:
    """Policy samples of a cache, one row each: observation, episode, action id, argument slots
    (S, 2) (-1: none), step, done, taken at a keypoint."""
    observation: np.ndarray
    episode: np.ndarray
    action: np.ndarray
    slots: np.ndarray
    step: np.ndarray
    done: np.ndarray
    at_keypoint: np.ndarray

    def __len__(self) -> int:
        return len(self.observation)


def policy_samples(cache: FrameCache) -> Samples:
    """Keypoint and done samples of every episode of `cache` (see the module doc)."""
    act, prog, isk = cache.array("action"), cache.array("progress"), cache.array("is_keypoint")
    rows = []
    for i, e in enumerate(cache.episodes):
        lo, T = e["start"], e["steps"]
        a = np.asarray(act[lo:lo + T], np.int64)
        p = np.asarray(prog[lo:lo + T], np.int64)
        k = np.asarray(isk[lo:lo + T], bool)
        if (a[:, 0] < 0).any() or (a[:, 1] < 0).any():
            raise DatasetError(f"{cache.path}: episode {e['path']} has observations without an action or argument")
        # a finished episode's last observation is the done sample of its last action; an unfinished
        # (DAgger) episode ends before a move, so its last observation is a keypoint sample like the rest
        finished = e.get("success", True)
        n = T - 1 if finished else T
        t = np.arange(n)
        rows.append(np.column_stack([lo + t, np.full(n, i), a[t], p[t, 0], np.zeros(n), k[t]]))
        ends = np.flatnonzero((a[1:] != a[:-1]).any(1) | (p[1:, 0] < p[:-1, 0])) + 1     # a new action starts
        last = np.array([T - 1] if finished else [], np.int64)
        done_at = np.concatenate([ends, last])
        done_of = np.concatenate([ends - 1, last])                                        # the finished action
        rows.append(np.column_stack([lo + done_at, np.full(len(done_at), i), a[done_of], p[done_of, 1],
                                     np.ones(len(done_at)), k[done_at]]))
    r = np.concatenate(rows).astype(np.int64)
    return Samples(r[:, 0], r[:, 1], r[:, 2], r[:, 3:5], r[:, 5], r[:, 6].astype(bool), r[:, 7].astype(bool))


def group_by_action(samples: Samples, index: np.ndarray) -> list[np.ndarray]:
    """The samples `index` split by action (one array per action present)."""
    a = samples.action[index]
    return [index[a == k] for k in np.unique(a)]


def draw(rng: np.random.Generator, groups: list[np.ndarray], n: int) -> np.ndarray:
    """n samples: a group uniformly, then one of its samples (with one group: uniform sampling)."""
    if not n or not groups:
        return np.zeros(0, np.int64)
    if len(groups) == 1:
        return rng.choice(groups[0], n, replace=len(groups[0]) < n)
    return np.array([rng.choice(groups[g]) for g in rng.integers(len(groups), size=n)], np.int64)


def subset(samples: Samples, keep: np.ndarray) -> Samples:
    return Samples(*(getattr(samples, f)[keep] for f in Samples.__dataclass_fields__))


class Batches:
    """Samples of a `FrameCache` as (scene, action, step) inputs and targets."""

    def __init__(self, cache: FrameCache, cameras: tuple[str, ...], size: int, whole_scene: bool = False):
        self.cache = cache
        self.whole_scene = whole_scene
        self.camera_index = cache.camera_index(cameras)
        if cache.config.size != size:
            raise DatasetError(f"{cache.path}: cached at {cache.config.size} px, the policy's encoder takes {size} px "
                               f"(rebuild the cache with --size {size} or set the encoder's size)")
        self.samples = policy_samples(cache)
        # per episode, which of its objects' yaw shows (what the yaw loss supervises)
        self.yaw_shows = [np.array([t in YAW_TYPES for t in _types(e)] + [False], bool) for e in cache.episodes]

    @classmethod
    def of(cls, cache: FrameCache, net: KeypointNet) -> "Batches":
        """The batches `net` reads: its cameras, size and slots."""
        return cls(cache, net.cameras, net.size, net.config.whole_scene)

    def get(self, idx: np.ndarray, augment: np.random.Generator | None = None
            ) -> tuple[np.ndarray, dict, torch.Tensor, torch.Tensor, dict]:
        """(the sample rows in batch order (sorted by observation), scene, action (B,), step (B,),
        targets: keypoint (B, 8), rotation (B, 3, 3), done (B,), and for supervision only the
        slots' positions (B, N, 3) and masks (B, C, S, S) (slot + 1 of each pixel)). The slots are
        the action's arguments, or with `whole_scene` every object of the episode, the scene then
        saying which are the arguments (`arguments` (B, 2), -1: none).
        `augment`: a generator for `grounding.augment` (training batches), None for none."""
        from sim.keypoint import quaternion_to_matrix
        s, c, cams = self.samples, self.cache, self.camera_index
        idx = np.asarray(idx)[np.argsort(s.observation[idx], kind="stable")]
        m, eps, slots = s.observation[idx], s.episode[idx], s.slots[idx]
        if self.whole_scene:
            count = np.array([len(c.episodes[e]["objects"]) for e in eps])
            N = int(count.max())
            have = (np.arange(N)[None] < count[:, None])
            take = np.where(have, np.arange(N)[None], 0)
            slots = np.where(have[:, :1], slots, -1)          # (rows always have a first argument)
        else:
            count = 1 + (slots[:, 1] >= 0)
            N = int(count.max())
            have = (np.arange(N)[None] < count[:, None])
            take = np.where(have, slots[:, :N], 0)
        refs = np.asarray(c.array("references")[eps])[np.arange(len(idx))[:, None], take] * have[..., None, None, None]
        scene = scene_arrays(c.array("rgb")[m][:, cams], c.array("depth")[m][:, cams], c.array("K")[m][:, cams],
                             c.array("X_WC")[m][:, cams], c.array("robot")[m], c.array("ee_pose")[m], refs, count)
        kp = np.asarray(c.array("keypoint")[m], np.float32)
        pose = np.asarray(c.array("poses")[m], np.float32)[np.arange(len(idx))[:, None], take]         # (B, N, 4, 4)
        poses = pose[..., :3, 3] * have[..., None]
        raw = np.asarray(c.array("mask")[m][:, cams]).astype(np.int64)
        masks = np.zeros(raw.shape, np.uint8)
        for k in range(N):
            masks[(raw == (take[:, k] + 1)[:, None, None, None]) & have[:, k, None, None, None]] = k + 1
        masks = torch.from_numpy(masks)
        if augment is not None:
            scene, masks = augment_scene(scene, masks, c.array("K")[m][:, cams], augment)
        if self.whole_scene:
            scene["arguments"] = torch.from_numpy(np.asarray(slots[:, :2], np.int64))
        x_axis = pose[..., :2, 0]                                                                     # (B, N, 2)
        yaw = x_axis / np.maximum(np.linalg.norm(x_axis, axis=-1, keepdims=True), 1e-6)
        known = np.stack([self.yaw_shows[e][np.minimum(t, len(self.yaw_shows[e]) - 1)] for e, t in zip(eps, take)]) & have
        targets = {"keypoint": torch.from_numpy(kp),
                   "rotation": torch.from_numpy(np.stack([quaternion_to_matrix(q) for q in kp[:, 3:7]]).astype(np.float32)),
                   "done": torch.from_numpy(s.done[idx].astype(np.float32)),
                   "positions": torch.from_numpy(poses), "masks": masks,
                   "yaw": torch.from_numpy(yaw.astype(np.float32)), "yaw_known": torch.from_numpy(known)}
        return idx, scene, torch.from_numpy(s.action[idx]), torch.from_numpy(s.step[idx]), targets


def precise_anchors(action: torch.Tensor, targets: dict, cfg: TrainConfig, step: int) -> torch.Tensor | None:
    """`KeypointNet.forward`'s `located` for a batch: the arguments' true positions plus normal
    `precise_anchor_noise` (seeded by the step) for the samples of `precise_anchors` actions, NaN (the
    encoder's own) for the others; None when there are none."""
    if not cfg.precise_anchors:
        return None
    names = actions()
    ids = torch.tensor([names.index(a) for a in cfg.precise_anchors], device=action.device)
    rows = torch.isin(action.to(ids.device), ids)
    if not rows.any():
        return None
    true = targets["positions"]
    noise = torch.from_numpy(np.random.default_rng([cfg.seed, 13, step]).normal(0.0, cfg.precise_anchor_noise,
                                                                                 tuple(true.shape))).to(true)
    return torch.where(rows[:, None, None].to(true.device), true + noise, torch.full_like(true, float("nan")))


def sample_losses(out: dict, targets: dict, cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """Per-sample (B,) loss terms and their weighted sum "loss" (keypoint terms only where not done)."""
    kp, done = targets["keypoint"], targets["done"]
    move = 1.0 - done
    if "positions" in out:
        translation, rotation, choice = hypothesis_terms(out, kp[:, :3], targets["rotation"], cfg)
    else:
        translation = (out["position"] - kp[:, :3]).abs().sum(-1)
        rotation = (out["rotation"] - targets["rotation"]).square().sum((-1, -2))
        choice = torch.zeros_like(move)
    terms = {"translation": translation * move, "rotation": rotation * move, "choice": choice * move,
             "gripper": F.binary_cross_entropy_with_logits(out["gripper"], kp[:, 7], reduction="none") * move,
             "done": F.binary_cross_entropy_with_logits(out["done"], done, reduction="none")}
    terms["heat"] = (heat_loss(out["heat"], out["cells"], out["cells_valid"], kp[:, :3], cfg.heat_sigma) * move
                     if cfg.heat_weight > 0 and "heat" in out else torch.zeros_like(move))
    terms["anchor"] = (anchor_loss(out["anchors"], out["anchor_points"], out["anchor_present"], kp[:, :3]) * move
                       if cfg.anchor_weight > 0 and "anchors" in out else torch.zeros_like(move))
    terms["yaw"] = yaw_loss(out["yaw"], targets) if "yaw" in out and "yaw" in targets else torch.zeros_like(move)
    terms["loss"] = (cfg.translation_weight * terms["translation"] + cfg.rotation_weight * terms["rotation"]
                     + cfg.gripper_weight * terms["gripper"] + cfg.done_weight * terms["done"]
                     + cfg.heat_weight * terms["heat"] + cfg.anchor_weight * terms["anchor"]
                     + cfg.choice_weight * terms["choice"] + cfg.yaw_weight * terms["yaw"])
    return terms


YAW_TYPES = frozenset({"drawer", "tap", "rack", "grill", "button", "pad", "dustpan"})
"""PDDL types of the fixtures whose yaw the images show (jars, bowls and markers are round; movable
objects turn freely and may be symmetric): the yaw loss supervises only these."""


def _types(episode: dict) -> list[str]:
    t = episode.get("types", [])
    return ast.literal_eval(t) if isinstance(t, str) else list(t)


def yaw_loss(yaw: torch.Tensor, targets: dict) -> torch.Tensor:
    """(B,) mean squared error of the unit (cos, sin) yaw of the arguments whose yaw shows (0: none)."""
    known = targets["yaw_known"].to(yaw)
    err = (F.normalize(yaw, dim=-1, eps=1e-6) - targets["yaw"]).square().sum(-1)             # (B, N)
    return (err * known).sum(-1) / known.sum(-1).clamp_min(1.0)


def hypothesis_terms(out: dict, position: torch.Tensor, rotation: torch.Tensor, cfg: TrainConfig
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B,) translation L1 and rotation squared error of the hypotheses, each weighted by its
    responsibility for the label, plus `hypothesis_relax` of their plain mean, and the choice's
    cross-entropy to the responsibilities: softmax(-error / `hypothesis_temperature`), the error
    being the weighted sum of both terms (a soft winner-takes-all; temperature 0: all on the
    nearest). They are the fit's alone, not the choice's too as in EM: a confident wrong choice
    would otherwise teach its own hypothesis the other mode, averaging them again. A temperature of a few centimetres' error splits the hypotheses only over labels whose
    modes lie farther apart (pour's two sides, 12 cm) and keeps them one where the labels merely
    scatter, where a choice between halves of the scatter would be a coin toss."""
    t = (out["positions"] - position[:, None]).abs().sum(-1)                        # (B, K)
    r = (out["rotations"] - rotation[:, None]).square().sum((-1, -2))
    error = (cfg.translation_weight * t + cfg.rotation_weight * r).detach()
    log_choice = out["choice"].log_softmax(-1)
    if cfg.hypothesis_temperature > 0:
        w = (-error / cfg.hypothesis_temperature).softmax(-1)
    else:
        w = F.one_hot(error.argmin(-1), error.shape[-1]).to(error)
    e = cfg.hypothesis_relax
    def mix(x):
        return (1 - e) * (w * x).sum(-1) + e * x.mean(-1)
    return mix(t), mix(r), -(w * log_choice).sum(-1)


def heat_target(cells: torch.Tensor, valid: torch.Tensor, target: torch.Tensor, sigma: float) -> torch.Tensor:
    """The heat map a keypoint asks for, as RVT-2 supervises its heat maps: cells (B, ..., 3) world
    points, valid (B, ...), target (B, 3) -> (B, ...) a distribution over the valid cells, a Gaussian
    (`sigma` m) in how much farther each cell's point is from the target than the nearest one's (the
    surface the keypoint is at, or above: an approach hovers over what it will touch)."""
    B = cells.shape[0]
    d = (cells.reshape(B, -1, 3) - target[:, None]).norm(dim=-1)
    ok = valid.reshape(B, -1)
    d = d.masked_fill(~ok, float("inf"))
    excess = d - d.min(-1, keepdim=True).values
    logits = (-0.5 * (excess / sigma).square()).masked_fill(~ok, float("-inf"))
    t = torch.where(ok.any(-1, keepdim=True), logits, 0.0).softmax(-1) * ok
    return t.reshape(valid.shape)


def heat_loss(heat: torch.Tensor, cells: torch.Tensor, valid: torch.Tensor, target: torch.Tensor,
              sigma: float) -> torch.Tensor:
    """(B,) KL(heat_target || heat) of the policy's heat map (B, C, s, s) (0 for a sample without
    any depth return)."""
    t = heat_target(cells, valid, target, sigma).flatten(1)
    h = heat.flatten(1)
    kl = (t * (t.clamp_min(1e-12).log() - h.clamp_min(1e-12).log())).sum(-1)
    return kl * valid.flatten(1).any(-1)


def anchor_loss(weights: torch.Tensor, points: torch.Tensor, present: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B,) cross-entropy of the anchor weights (B, K) to the present anchor whose point (B, K, 3)
    lies nearest the keypoint (B, 3): the translation commits to one frame (an argument, the hand,
    the heat-map point) and the bounded offset says where in it. The points are not trained by it."""
    d = (points.detach() - target[:, None]).norm(dim=-1).masked_fill(~present, float("inf"))
    nearest = d.argmin(-1, keepdim=True)
    return -weights.gather(-1, nearest)[:, 0].clamp_min(1e-12).log()


def auxiliary_losses(enc: dict, scene: dict, targets: dict, cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """The encoder's located-position L1 and soft-segmentation cross-entropy on the argument slots."""
    out = {}
    where = enc.get("position")
    if cfg.locate_weight > 0 and where is not None:
        present = torch.arange(where.shape[1], device=where.device)[None] < scene["count"][:, None]
        out["locate"] = ((where - targets["positions"]).abs().sum(-1) * present).sum() / present.sum()
    att = enc.get("attention")
    if cfg.mask_weight > 0 and att is not None:
        masks = targets["masks"]
        target = mask_targets(masks, att.shape[1], masks.shape[-1] // att.shape[-1])
        seen = target.flatten(2).sum(-1) > 0
        ce = -(target * att.clamp_min(1e-8).log()).flatten(2).sum(-1)
        out["mask"] = (ce * seen).sum() / seen.sum().clamp_min(1)
    return out


def _to(batch_part: dict, device) -> dict:
    return {k: v.to(device) for k, v in batch_part.items()}


def run_batches(net: KeypointNet, batches: Batches, idx: np.ndarray, device, cfg: TrainConfig, batch: int = 32):
    """Yield (sample rows, outputs, targets, per-sample loss terms) over `idx`, without gradients."""
    was = net.training
    net.eval()
    try:
        with torch.no_grad():
            for lo in range(0, len(idx), batch):
                rows, scene, action, step, targets = batches.get(idx[lo:lo + batch])
                out = net(_to(scene, device), action.to(device), step.to(device))
                targets = _to(targets, device)
                yield rows, out, targets, sample_losses(out, targets, cfg)
    finally:
        net.train(was)


def metrics(net: KeypointNet, batches: Batches, idx: np.ndarray, device, cfg: TrainConfig) -> dict[str, float]:
    """Mean loss, translation error (m), rotation error (deg), gripper and done accuracy of samples `idx`."""
    acc = {k: [] for k in ("loss", "translation_m", "rotation_deg", "gripper_acc", "done_acc")}
    for _, out, t, losses in run_batches(net, batches, idx, device, cfg):
        move = t["done"] < 0.5
        acc["loss"].append(losses["loss"])
        acc["done_acc"].append(((out["done"] > 0) == ~move).float())
        acc["translation_m"].append((out["position"] - t["keypoint"][:, :3]).norm(dim=-1)[move])
        acc["rotation_deg"].append(rotation_error_deg(out["rotation"], t["rotation"])[move])
        acc["gripper_acc"].append(((out["gripper"] > 0) == (t["keypoint"][:, 7] > 0.5)).float()[move])
    return {k: float(torch.cat(v).mean()) if v and sum(len(x) for x in v) else float("nan") for k, v in acc.items()}


def dataset_losses(net: KeypointNet, cache_path: str | Path, index: np.ndarray | None = None,
                   config: TrainConfig = TrainConfig()) -> dict[str, dict[str, float]]:
    """Per action: {"loss": mean loss over its samples, "loss_keypoints": over those at keypoints,
    "n": samples, and over its moving samples at keypoints the median errors "translation_cm",
    "height_cm" (its vertical part) and "rotation_deg", and of its first keypoint alone (predicted
    where the action starts) "first_translation_cm" and "first_rotation_deg", with object frames "yaw_deg": the
    median yaw error of its fixture arguments whose yaw shows} of a cache (only the samples of observations
    `index`, when given)."""
    device = next(net.parameters()).device
    batches = Batches.of(open_caches(cache_path), net)
    s = batches.samples
    idx = np.arange(len(s)) if index is None else np.flatnonzero(np.isin(s.observation, np.asarray(index)))
    names = actions()
    sums: dict[str, list[float]] = {}
    errors: dict[str, list[tuple[float, float, float]]] = {}
    yaws: dict[str, list[float]] = {}
    for rows, out, t, losses in run_batches(net, batches, idx, device, config):
        d = (out["position"] - t["keypoint"][:, :3]).cpu().numpy()
        rot = rotation_error_deg(out["rotation"], t["rotation"]).cpu().numpy()
        if "yaw" in out:
            cos = (F.normalize(out["yaw"], dim=-1, eps=1e-6) * t["yaw"]).sum(-1).clamp(-1.0, 1.0)
            yaw_deg = torch.rad2deg(torch.acos(cos)).masked_fill(~t["yaw_known"], float("nan")).cpu().numpy()
            for r, row in zip(rows, yaw_deg):
                yaws.setdefault(names[s.action[r]], []).extend(float(v) for v in row if np.isfinite(v))
        for r, loss, dr, dg in zip(rows, losses["loss"].cpu().numpy(), d, rot):
            name = names[s.action[r]]
            a = sums.setdefault(name, [0.0, 0, 0.0, 0])
            a[0] += float(loss)
            a[1] += 1
            if s.at_keypoint[r]:
                a[2] += float(loss)
                a[3] += 1
                if not s.done[r]:
                    errors.setdefault(name, []).append((100 * float(np.linalg.norm(dr)), 100 * abs(float(dr[2])),
                                                        float(dg), float(s.step[r] == 0)))
    out = {}
    for name, a in sorted(sums.items()):
        e = np.asarray(errors.get(name, []), float).reshape(-1, 4)
        med = np.median(e[:, :3], axis=0) if len(e) else np.full(3, np.nan)
        first = e[e[:, 3] > 0]
        med0 = np.median(first[:, [0, 2]], axis=0) if len(first) else np.full(2, np.nan)
        out[name] = {"loss": a[0] / a[1], "loss_keypoints": a[2] / a[3] if a[3] else float("nan"), "n": a[1],
                     "translation_cm": float(med[0]), "height_cm": float(med[1]), "rotation_deg": float(med[2]),
                     "first_translation_cm": float(med0[0]), "first_rotation_deg": float(med0[1])}
        if yaws.get(name):
            out[name]["yaw_deg"] = float(np.median(yaws[name]))     # object frames: fixture arguments' yaw
    return out


def initial_net(config: PolicyConfig, init_encoder: str | Path | None = None) -> KeypointNet:
    """A fresh net; with `init_encoder` its encoder (model, config, weights) from a grounding checkpoint."""
    if init_encoder is None:
        return KeypointNet(config)
    from grounding.models import load_checkpoint as load_grounder
    from grounding.models import model_name
    grounder, _ = load_grounder(init_encoder)
    name, options = model_name(grounder), json.loads(json.dumps(asdict(grounder.config)))
    asked = config.encoder_options
    clash = [k for k, v in asked.items() if options.get(k) != (list(v) if isinstance(v, tuple) else v)]
    if clash:
        raise ValueError(f"--init-encoder {init_encoder}: its {name} config has other {', '.join(clash)} "
                         f"than the policy config asks for")
    net = KeypointNet(replace(config, encoder=name, encoder_config=options))
    missing, unexpected = net.encoder.load_state_dict(grounder.state_dict(), strict=False)
    foreign = [k for k in unexpected if k.split(".")[0] not in DECODER_ONLY[name]]
    if missing or foreign:
        raise DatasetError(f"{init_encoder}: its weights do not fit the policy's encoder "
                           f"(missing {missing[:3]}, unexpected {foreign[:3]})")
    return net


def train(data: str, out: str, minutes: float = 60.0, config: TrainConfig = TrainConfig(),
          policy_config: PolicyConfig = PolicyConfig(), resume: bool = False, progress: bool = True,
          max_steps: int | None = None, threads: int | None = None, init_encoder: str | None = None,
          init: str | None = None) -> dict:
    """Train (or resume) and return the last step's summary; see the module doc. `threads`: torch's
    intra-op threads (give 1 where other processes share the cores). `init`: start from this policy
    checkpoint's weights and config (fine-tuning: a new schedule and optimiser; ignored when resuming)."""
    run = Run(out, minutes, max_steps, threads, resume)
    device, last, state, resuming = run.device, run.last, run.state, run.resuming
    if resuming:
        net, info = load_checkpoint(last, device)
        net.train()
        state.update(info.get("state", {}))
        config = TrainConfig(**info["train"])
    elif init:
        if init_encoder:
            raise ValueError("--init starts the whole policy: give no --init-encoder with it")
        net, _ = load_checkpoint(init, device)
        net.train()
        pc, nc = policy_config, net.config
        if (pc.hypotheses, pc.heading_offset, pc.pair_frame, pc.object_frames) != (1, False, False, False):
            net = extend_head(net, max(pc.hypotheses, nc.hypotheses), pc.heading_offset or nc.heading_offset,
                              config.seed, pair_frame=pc.pair_frame or nc.pair_frame,
                              object_frames=pc.object_frames or nc.object_frames)
    else:
        torch.manual_seed(config.seed)
        net = initial_net(policy_config, init_encoder).to(device).train()
    if config.precise_anchors and net.config.whole_scene:
        raise ValueError("TrainConfig.precise_anchors: the true positions are the arguments', not a whole scene's slots")
    cache = open_caches(data)
    batches = Batches.of(cache, net)
    s = batches.samples
    demos = getattr(cache, "parts", [cache])[0]     # validation episodes come from the first cache only
    held = held_out_episodes(demos, config.val_fraction, config.seed) if config.val_fraction > 0 else []
    is_val = np.isin(s.observation, episode_observations(cache, held))
    pool = np.flatnonzero(~is_val)
    if not len(pool):
        raise DatasetError(f"{cache.path}: no training samples left after holding out validation episodes")
    at_kp = pool[s.at_keypoint[pool]]
    val_pool = np.flatnonzero(is_val & s.at_keypoint)
    val_index = None
    if len(val_pool):
        n = min(config.val_observations, len(val_pool))
        val_index = np.sort(np.random.default_rng([config.seed, 5]).choice(val_pool, n, replace=False))
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng([config.seed, 3])
    if resuming:
        run.restore(opt, rng)
    per_sample = ["translation", "rotation", "gripper", "heat", "anchor", "choice"]    # keypoint terms, per moving sample
    parts_names = [*per_sample, "done", "locate", "mask"]
    val_names = ["loss", "translation_m", "rotation_deg", "gripper_acc", "done_acc"]
    header = ["step", "seconds", "lr", "loss", *parts_names, *(f"val_{k}" for k in val_names)]
    logf, writer = run.log(header, resuming) if run.main else (None, None)
    ddp = run.wrap(net)                            # what trains (DistributedDataParallel when data-parallel)
    bar = run.bar("train policy", state["step"], progress)
    run.start(state["seconds"])
    running: list[list[float]] = []
    n_kp = int(round(config.keypoint_share * config.batch)) if len(at_kp) else 0
    by_action = group_by_action(s, at_kp) if config.balance_actions else [at_kp]
    lr = config.lr

    def validate() -> dict | None:
        return metrics(net, batches, val_index, device, config) if val_index is not None and run.main else None

    def checkpoint(val: dict | None) -> None:
        if not run.main:
            return
        extra = {"state": {**state, "seconds": run.seconds()}, "data": str(data),
                 "init_encoder": None if init_encoder is None else str(init_encoder), "init": init}
        save_checkpoint(last, net, config, extra)
        run.save_state(opt, rng)
        if val is not None and math.isfinite(val["loss"]) and (state["best"] is None or val["loss"] < state["best"]):
            state["best"] = val["loss"]
            extra["state"]["best"] = val["loss"]
            save_checkpoint(run.best, net, config, extra)

    while run.running(state["step"]):
        lr = config.lr_at(run.progress(state["step"]))
        for group in opt.param_groups:
            group["lr"] = lr
        idx = run.shard(np.concatenate([draw(rng, by_action, n_kp),
                                        rng.choice(pool, config.batch - n_kp, replace=len(pool) < config.batch - n_kp)]))
        aug = np.random.default_rng(run.seed(config.seed, 11, state["step"])) if config.augment else None
        _, scene, action, step, targets = batches.get(idx, aug)
        scene, targets = _to(scene, device), _to(targets, device)
        outputs = ddp(scene, action.to(device), step.to(device),
                      precise_anchors(action, targets, config, state["step"]))
        terms = sample_losses(outputs, targets, config)
        aux = auxiliary_losses(outputs["encoding"], scene, targets, config)
        loss = terms["loss"].mean() + config.locate_weight * aux.get("locate", 0.0) + \
            config.mask_weight * aux.get("mask", 0.0)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        state["step"] += 1
        move = (1 - targets["done"]).sum().clamp_min(1)
        # the logged terms are the global batch's: each process's share, averaged over the processes
        running.append(run.mean(torch.tensor(
            [float(loss.detach())] + [float(terms[k].detach().sum() / move) for k in per_sample]
            + [float(terms["done"].detach().mean())] + [float(aux[k].detach()) if k in aux else 0.0
                                                       for k in ("locate", "mask")], device=device)).tolist())
        bar.update(1)
        bar.set_postfix(loss=f"{running[-1][0]:.3f}")
        if state["step"] % config.eval_every == 0:
            val = validate()
            mean = np.mean(running, axis=0)
            running = []
            if run.main:
                writer.writerow([state["step"], round(run.seconds(), 1), f"{lr:.3g}", *np.round(mean, 5),
                                 *(("" if val is None else round(val[k], 5)) for k in val_names)])
                logf.flush()
            checkpoint(val)
    bar.close()
    val = validate()
    checkpoint(val)
    if run.main:
        logf.close()
    run.close()
    return {"step": state["step"], "val": val, "best_val_loss": state["best"]}


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m policy.train", epilog=1)
    ap.add_argument("--data", required=True,
                    help="frame cache of the training split (python -m grounding.train.cache); several: comma-separated "
                         "(the demonstrations' first: validation episodes come from it), e.g. with policy.dagger's")
    ap.add_argument("--out", required=True, help="run directory (checkpoints, log.csv)")
    ap.add_argument("--minutes", type=float, default=60.0, help="time budget (the cosine schedule spans it)")
    ap.add_argument("--steps", "--max-steps", dest="max_steps", type=int,
                    help="a step budget (the schedule spans it; with --minutes, whichever ends first); needed "
                         "data-parallel (torchrun --nproc-per-node N -m policy.train ...), the global batch kept")
    ap.add_argument("--seed", type=int, default=TrainConfig.seed)
    ap.add_argument("--batch", type=int, default=TrainConfig.batch)
    ap.add_argument("--eval-every", type=int, default=TrainConfig.eval_every)
    ap.add_argument("--val-fraction", type=float, default=TrainConfig.val_fraction)
    ap.add_argument("--encoder", choices=("ootamp", "pertamp"), help="scene encoder (default ootamp)")
    ap.add_argument("--init-encoder", metavar="GROUNDING_CHECKPOINT",
                    help="start the encoder from a grounding checkpoint (its model and config)")
    ap.add_argument("--config", default="{}",
                    help='policy config overrides as JSON, e.g. \'{"translation": "regress", '
                         '"encoder_config": {"size": 32}}\'')
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.safetensors")
    ap.add_argument("--init", metavar="POLICY_CHECKPOINT", help="start from this policy's weights and config (fine-tuning)")
    ap.add_argument("--no-augment", action="store_true", help="no colour / camera-turn augmentation")
    ap.add_argument("--natural-actions", action="store_true",
                    help="keypoint samples as the data has them (default: every action equally often)")
    ap.add_argument("--heat-weight", type=float, default=TrainConfig.heat_weight,
                    help="weight of the heat-map supervision (0: the heat map learns only through the translation)")
    ap.add_argument("--anchor-weight", type=float, default=TrainConfig.anchor_weight,
                    help="weight of the anchor-choice cross-entropy (the anchor nearest the keypoint; 0: off)")
    ap.add_argument("--hypothesis-temperature", type=float, default=TrainConfig.hypothesis_temperature,
                    help="K > 1 hypotheses: error scale of their responsibilities (0: the nearest takes all)")
    ap.add_argument("--lr", type=float, default=TrainConfig.lr, help="peak learning rate (lower it to fine-tune)")
    ap.add_argument("--threads", type=int, help="torch threads (default: every core)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        overrides = json.loads(args.config)
        if not isinstance(overrides, dict):
            raise ValueError(f"--config: a JSON object, got {args.config!r}")
        if args.encoder:
            if args.init_encoder:
                raise ValueError("--encoder and --init-encoder: the grounding checkpoint decides the encoder")
            overrides["encoder"] = args.encoder
        if args.init and (set(overrides) - set(HEAD_EXTENSIONS) or args.encoder):
            raise ValueError("--init takes its checkpoint's policy config: give no --config (but "
                             f"{' or '.join(HEAD_EXTENSIONS)}, to extend its head) or --encoder with it")
        cfg = TrainConfig(batch=args.batch, eval_every=args.eval_every, val_fraction=args.val_fraction, seed=args.seed,
                          augment=not args.no_augment, balance_actions=not args.natural_actions,
                          heat_weight=args.heat_weight, anchor_weight=args.anchor_weight, lr=args.lr,
                          hypothesis_temperature=args.hypothesis_temperature)
        result = train(args.data, args.out, args.minutes, cfg, PolicyConfig(**overrides), args.resume,
                       not args.no_progress, args.max_steps, args.threads, args.init_encoder, args.init)
    except (DatasetError, ValueError, TypeError) as err:
        return fail(err)
    return publish(json.dumps(result))


if __name__ == "__main__":
    sys.exit(main())
