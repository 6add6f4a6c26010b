"""python -m grounding.train: train a grounder on a frame cache, resumable.

    python -m grounding.train.cache data/demos/train --out data/cache/train-64
    python -m grounding.train --model ootamp --data data/cache/train-64 --out runs/ootamp --minutes 120 \
        [--seed 0] [--resume] [--val CACHE | --val-fraction 0.05]

Validation: `--val-fraction` of each task's training episodes are held out (default 5%), or a
separate `--val` cache; never the test split, which only scores the result. Every
`--eval-every` steps: validation macro-F1 (on a fixed subset), a line in
OUT/log.csv, and an atomic checkpoint (OUT/last.safetensors + OUT/last.opt.pt); the best by
validation macro-F1 is OUT/best.safetensors. `--resume` continues from the last checkpoint:
model, optimiser, step and random state; `--init CHECKPOINT` fine-tunes a grounder (its
calibration reset, refitted after). Training batches are augmented (`grounding.augment`: colours
and camera turns; `--no-augment`). CPU by default, CUDA when present.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail, publish

from common.training import Run

import json
import sys
from dataclasses import asdict, dataclass

import numpy as np
import torch

from grounding.atoms import atom_rows, predicates
from grounding.inputs import scene_arrays
from grounding.models import build_model, load_checkpoint, model_classes, save_checkpoint
from grounding.train.augment import AugmentConfig
from grounding.train.augment import augment as augment_scene
from grounding.train.cache import FrameCache, open_caches
from planner import Atom
from sim.dataset import DatasetError


@dataclass(frozen=True)
class TrainConfig:
    batch: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    locate_weight: float = 5.0        # L1 (m) of each object's position against its box centre
    schedule: str = "cosine"          # learning rate over the time budget: "cosine" (to 0 at the end,
                                      # after a 2% warm-up) or "constant"
    mask_weight: float = 0.5          # cross-entropy of each object's soft segmentation (`locate`'s
                                      # attention) against its share of each cell's pixels (0: off)
    balance: bool = True              # weight (predicate, truth) classes equally (False: natural)
    eval_every: int = 200
    val_observations: int = 512
    val_fraction: float = 0.05        # without a separate --val cache: this share of the training
                                      # cache's episodes (per task) is held out for validation
    augment: bool = True              # colours and camera turns (grounding.augment) on training batches
    object_colour: float = 0.0        # with augment: probability of an object's own colour (AugmentConfig.object_colour)
    mix: tuple[float, ...] = ()       # with comma-separated data: each cache's share of a batch (normalised);
                                      # () draws every observation alike (each cache by its size)
    seed: int = 0

    def __post_init__(self):
        if not 0.0 <= self.object_colour <= 1.0:
            raise ValueError(f"TrainConfig.object_colour: a probability in [0, 1], got {self.object_colour}")
        if self.eval_every < 1:
            raise ValueError(f"TrainConfig.eval_every: at least 1 step, got {self.eval_every}")
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"TrainConfig.schedule: 'cosine' or 'constant', got {self.schedule!r}")
        object.__setattr__(self, "mix", tuple(self.mix))       # a list when read back from a checkpoint's JSON
        if self.mix and (min(self.mix) < 0 or sum(self.mix) <= 0):
            raise ValueError(f"TrainConfig.mix: shares >= 0 with a positive sum, got {self.mix}")

    def lr_at(self, progress: float) -> float:
        """The learning rate at `progress` in [0, 1] of the training budget."""
        if self.schedule == "constant":
            return self.lr
        p = min(max(progress, 0.0), 1.0)
        warm = min(1.0, p / 0.02)
        return float(self.lr * warm * 0.5 * (1.0 + np.cos(np.pi * p)))


class Batches:
    """Observation batches of a `FrameCache` as model inputs, atom rows, labels and positions."""

    def __init__(self, cache: FrameCache, cameras: tuple[str, ...], converse: bool):
        self.cache = cache
        self.camera_index = cache.camera_index(cameras)
        self.rows = [atom_rows([Atom.parse(a) for a in e["atoms"]], e["objects"], converse) for e in cache.episodes]
        self.episode = np.concatenate([np.full(e["steps"], i) for i, e in enumerate(cache.episodes)])

    def get(self, index: np.ndarray, augment: np.random.Generator | None = None,
            augment_config: AugmentConfig = AugmentConfig()
            ) -> tuple[dict, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(scene batch, rows (B, A, 3) padded with predicate -1, labels (B, A), positions (B, N, 3),
        masks (B, C, S, S) uint8: object slot + 1 of each pixel). Positions and masks supervise only.
        `augment`: a generator for `grounding.augment` (training batches), None for none."""
        c = self.cache
        index = np.sort(np.asarray(index))
        cams = self.camera_index
        eps = self.episode[index]
        counts = np.array([len(c.episodes[e]["objects"]) for e in eps])
        n = int(counts.max())
        scene = scene_arrays(c.array("rgb")[index][:, cams], c.array("depth")[index][:, cams],
                             c.array("K")[index][:, cams], c.array("X_WC")[index][:, cams], c.array("robot")[index],
                             c.array("ee_pose")[index], c.array("references")[eps, :n], counts)
        A = max(len(self.rows[e]) for e in eps)
        rows = torch.full((len(index), A, 3), -1, dtype=torch.int64)
        labels = torch.zeros(len(index), A)
        for k, (m, e) in enumerate(zip(index, eps)):
            r = self.rows[e]
            rows[k, :len(r)] = r
            labels[k, :len(r)] = torch.from_numpy(c.state(int(m)).astype(np.float32))
        positions = torch.from_numpy(np.asarray(c.array("poses")[index, :n, :3, 3], np.float32))
        masks = torch.from_numpy(np.ascontiguousarray(c.array("mask")[index][:, cams]))
        if augment is not None:
            scene, masks = augment_scene(scene, masks, c.array("K")[index][:, cams], augment, augment_config)
        return scene, rows, labels, positions, masks

    def class_weights(self) -> torch.Tensor:
        """(P, 2) weights of (predicate, truth) that give every class the same total weight."""
        P = len(predicates())
        counts = np.zeros((P, 2))
        for e, rows in zip(self.cache.episodes, self.rows):
            lo = e["state_start"]
            truth = np.asarray(self.cache.array("state")[lo:lo + e["steps"] * len(rows)]).reshape(e["steps"], -1)
            pred = rows[:, 0].numpy()
            for t in (0, 1):
                np.add.at(counts[:, t], pred, (truth == t).sum(0))
        present = counts > 0
        w = np.where(present, counts.sum() / np.maximum(counts, 1) / present.sum(), 0.0)
        return torch.from_numpy(w).float()


def held_out_episodes(cache: FrameCache, fraction: float, seed: int) -> list[int]:
    """Episodes of `cache` held out for validation: `fraction` of each task's (at least one when
    a task has two or more), chosen by `seed`."""
    return hold_out([(i, e["task"]) for i, e in enumerate(cache.episodes)], fraction, seed)


def hold_out(episodes, fraction: float, seed: int) -> list[int]:
    """Of (episode id, task) pairs in id order, the ids held out: `fraction` of each task's (at
    least one when a task has two or more), chosen by `seed`; random compositions (each its own
    task, `random-vV-<seed>`) count as one task per generator version."""
    from sim.tasks.random_compositions import parse_name
    rng = np.random.default_rng([seed, 7])
    by_task: dict[str, list[int]] = {}
    for i, task in episodes:
        drawn = parse_name(task)
        by_task.setdefault(task if drawn is None else f"random-v{drawn[0]}", []).append(i)
    out = []
    for task, eps in sorted(by_task.items()):
        k = int(round(fraction * len(eps)))
        k = max(k, 1) if len(eps) >= 2 and fraction > 0 else k
        out += sorted(rng.choice(eps, k, replace=False).tolist())
    return sorted(out)


def episode_observations(cache: FrameCache, episodes) -> np.ndarray:
    """The observation indices of `episodes` of `cache`."""
    return np.concatenate([np.arange(cache.episodes[e]["start"], cache.episodes[e]["start"] + cache.episodes[e]["steps"])
                           for e in episodes]) if len(episodes) else np.zeros(0, int)


def mask_targets(masks: torch.Tensor, objects: int, cell: int) -> torch.Tensor:
    """(B, C, S, S) slot + 1 per pixel -> (B, N, C, S/cell, S/cell): each object's share of each
    cell's pixels, normalised over every camera's cells (zero for an object nowhere in sight)."""
    onehot = torch.nn.functional.one_hot(masks.long(), objects + 1)[..., 1:].float()     # (B, C, S, S, N)
    B, C = masks.shape[:2]
    share = torch.nn.functional.avg_pool2d(onehot.permute(0, 1, 4, 2, 3).flatten(0, 1), cell)
    share = share.unflatten(0, (B, C)).transpose(1, 2)                                   # (B, N, C, s, s)
    return share / share.flatten(2).sum(-1).clamp_min(1e-9)[..., None, None, None]


def loss_fn(model, batch, weights: torch.Tensor | None, cfg: TrainConfig, device,
            mean=lambda t: t.detach()) -> tuple[torch.Tensor, dict]:
    """The training loss of a batch and its parts (floats). `mean`: the mean over data-parallel
    processes of a normaliser (`common.training.Run.mean`), so that every process's loss is its
    share of the whole global batch's."""
    scene, rows, labels, positions, masks = batch
    scene = {k: v.to(device) for k, v in scene.items()}
    rows, labels, positions = rows.to(device), labels.to(device), positions.to(device)
    logits, where, enc = model(scene, rows, extras=True)
    valid = rows[..., 0] >= 0
    w = valid.float()
    if weights is not None:
        w = w * weights[rows[..., 0].clamp_min(0), labels.long()]
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, labels, weight=w, reduction="sum") / mean(w.sum())
    out = {"bce": float(bce.detach())}
    loss = bce
    if where is not None:
        present = ~(torch.arange(where.shape[1], device=device)[None] >= scene["count"][:, None])
        l1 = ((where - positions).abs().sum(-1) * present).sum() / mean(present.sum().float())
        loss = loss + cfg.locate_weight * l1
        out["locate_m"] = float(l1.detach()) / 3
    att = enc.get("attention")
    if cfg.mask_weight > 0 and att is not None:
        target = mask_targets(masks.to(device), att.shape[1], masks.shape[-1] // att.shape[-1])
        seen = target.flatten(2).sum(-1) > 0                                             # (B, N)
        ce = -(target * att.clamp_min(1e-8).log()).flatten(2).sum(-1)
        mask_ce = (ce * seen).sum() / mean(seen.sum().float()).clamp_min(1)
        loss = loss + cfg.mask_weight * mask_ce
        out["mask_ce"] = float(mask_ce.detach())
    return loss, out


@torch.no_grad()
def predict(model, batches: Batches, index: np.ndarray, device, batch: int = 32):
    """(probabilities, labels, predicate ids) of every valid atom row of the observations `index`."""
    model.eval()
    ps, ys, ids = [], [], []
    for lo in range(0, len(index), batch):
        scene, rows, labels, *_ = batches.get(index[lo:lo + batch])
        logits, _ = model({k: v.to(device) for k, v in scene.items()}, rows.to(device))
        valid = rows[..., 0] >= 0
        ps.append(torch.sigmoid(logits).cpu()[valid])
        ys.append(labels[valid])
        ids.append(rows[..., 0][valid])
    model.train()
    return torch.cat(ps).numpy(), torch.cat(ys).numpy(), torch.cat(ids).numpy()


def macro_f1(p: np.ndarray, y: np.ndarray, ids: np.ndarray) -> tuple[float, dict[str, float]]:
    """Macro-F1 over the predicates present (threshold 0.5) and each predicate's F1. (With
    `converse` rows, right/behind are scored as the left/front rows they are.)"""
    out = {}
    for k, name in enumerate(predicates()):
        sel = ids == k
        if not sel.any():
            continue
        t, q = y[sel] > 0.5, p[sel] >= 0.5
        tp, fp, fn = int((t & q).sum()), int((~t & q).sum()), int((t & ~q).sum())
        out[name] = 2 * tp / max(1, 2 * tp + fp + fn) if (tp + fp + fn) else 1.0
    return float(np.mean(list(out.values()))) if out else 0.0, out


def draw_weights(cache: FrameCache, pool: np.ndarray, mix: tuple[float, ...]) -> np.ndarray | None:
    """Each pooled observation's probability of being drawn, so that part k of a `ConcatCache` gives
    `mix[k]` of a batch (normalised; None: uniform, each part by its size)."""
    if not mix:
        return None
    ends = np.cumsum([len(c) for c in getattr(cache, "parts", [cache])])
    if len(mix) != len(ends):
        raise ValueError(f"mix: {len(mix)} shares for {len(ends)} caches in {cache.path}")
    part = np.searchsorted(ends, pool, side="right")
    counts = np.bincount(part, minlength=len(mix))
    share = np.asarray(mix, float) / sum(mix)
    w = share[part] / np.maximum(counts[part], 1)
    return w / w.sum()


def train(model_name: str, data: str, out: str, val: str | None = None, minutes: float = 60.0,
          config: TrainConfig = TrainConfig(), model_config: dict | None = None, resume: bool = False,
          progress: bool = True, max_steps: int | None = None, threads: int | None = None,
          init: str | None = None) -> dict:
    """Train (or resume) and return the last step's summary; see the module doc. `threads`: torch's
    intra-op threads (default all cores; give 1 where other processes share the cores:
    oversubscribed, a small model's step was 50x slower here). `init`: start from the weights and
    model config of this checkpoint (a new schedule and optimiser; ignored when resuming)."""
    run = Run(out, minutes, max_steps, threads, resume, best=-1.0)
    device, last, state, resuming = run.device, run.last, run.state, run.resuming
    if resuming:
        model, extra = load_checkpoint(last, device)
        model.train()
        state.update(extra.get("state", {}))
        config = TrainConfig(**extra.get("train", asdict(config)))
    elif init:
        model, _ = load_checkpoint(init, device)
        if not isinstance(model, model_classes()[model_name][0]):
            raise ValueError(f"--init {init}: not a {model_name} checkpoint")
        if model_config:
            raise ValueError("--init takes its checkpoint's model config: give no --config with it")
        model.temperature.fill_(1.0)        # training learns uncalibrated logits; calibration is refitted after
        model.bias.zero_()
        model.train()
    else:
        torch.manual_seed(config.seed)
        model = build_model(model_name, model_config).to(device)
    cache = open_caches(data)
    batches = Batches(cache, model.config.cameras, model.config.converse)
    pool = np.arange(len(cache))                    # the observations training draws from
    if val:
        val_batches = Batches(open_caches(val), model.config.cameras, model.config.converse)
        val_pool = np.arange(len(val_batches.cache))
    elif config.val_fraction > 0:
        held = held_out_episodes(cache, config.val_fraction, config.seed)
        val_batches, val_pool = batches, episode_observations(cache, held)
        pool = np.setdiff1d(pool, val_pool)
    else:
        val_batches, val_pool = None, None
    weights = batches.class_weights().to(device) if config.balance else None
    draw = draw_weights(cache, pool, config.mix)
    augment_config = AugmentConfig(object_colour=config.object_colour)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng([config.seed, 3])
    if resume:
        run.restore(opt, rng)
    val_index = None
    if val_batches is not None and len(val_pool):
        n = min(config.val_observations, len(val_pool))
        val_index = np.sort(np.random.default_rng([config.seed, 5]).choice(val_pool, n, replace=False))
    logf, writer = (run.log(["step", "seconds", "loss", "bce", "locate_m", "mask_ce", "val_macro_f1"], resuming)
                    if run.main else (None, None))
    net = run.wrap(model)                          # what trains (DistributedDataParallel when data-parallel)
    bar = run.bar(f"train {model_name}", state["step"], progress)
    run.start(state["seconds"])
    result = {}
    running = []
    first = state["step"]

    def checkpoint(val_f1):
        if not run.main:
            return
        extra = {"state": {**state, "seconds": run.seconds()}, "train": asdict(config), "data": str(data),
                 "init": init}
        save_checkpoint(last, model, model_name, extra)
        run.save_state(opt, rng)
        if val_f1 is not None and val_f1 > state["best"]:
            state["best"] = val_f1
            save_checkpoint(run.best, model, model_name, extra)

    while run.running(state["step"]):
        for group in opt.param_groups:
            group["lr"] = config.lr_at(run.progress(state["step"]))
        index = run.shard(rng.choice(pool, config.batch, replace=draw is not None or len(pool) < config.batch, p=draw))
        aug = np.random.default_rng(run.seed(config.seed, 11, state["step"])) if config.augment else None
        loss, parts = loss_fn(net, batches.get(index, aug, augment_config), weights, config, device, run.mean)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        state["step"] += 1
        # the logged terms are the global batch's: each process's share, averaged over the processes
        running.append(run.mean(torch.tensor([float(loss.detach()), parts["bce"], parts.get("locate_m", 0.0),
                                              parts.get("mask_ce", 0.0)], device=device)).tolist())
        bar.update(1)
        bar.set_postfix(loss=f"{running[-1][0]:.3f}")
        if state["step"] % config.eval_every == 0:
            val_f1 = None
            if val_index is not None and run.main:
                val_f1, _ = macro_f1(*predict(model, val_batches, val_index, device))
            mean = np.mean(running, axis=0)
            running = []
            if run.main:
                writer.writerow([state["step"], round(run.seconds(), 1), *np.round(mean, 5),
                                 "" if val_f1 is None else round(val_f1, 4)])
                logf.flush()
            checkpoint(val_f1)
            result = {"step": state["step"], "val_macro_f1": val_f1, "loss": float(mean[0])}
    bar.close()
    val_f1 = macro_f1(*predict(model, val_batches, val_index, device))[0] if val_index is not None and run.main else None
    if state["step"] > first or not resuming:       # a finished run resumed changes nothing on disk
        checkpoint(val_f1)
    if run.main:
        logf.close()
    run.close()
    result.update(step=state["step"], val_macro_f1=val_f1, best=state["best"])
    return result


def parse_mix(text: str | None) -> tuple[float, ...]:
    """`--mix 1,1` as (1.0, 1.0); a one-line ValueError naming the flag otherwise."""
    if not text:
        return ()
    try:
        return tuple(float(w) for w in text.split(","))
    except ValueError:
        raise ValueError(f"--mix: comma-separated numbers, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m grounding.train", epilog=1)
    ap.add_argument("--model", default="ootamp", choices=tuple(model_classes()))
    ap.add_argument("--data", required=True, help="frame cache of the training split (python -m grounding.train.cache; several: comma-separated, read as one)")
    ap.add_argument("--val", help="frame cache of a validation split (default: held-out training episodes)")
    ap.add_argument("--val-fraction", type=float, default=TrainConfig.val_fraction,
                    help="share of each task's training episodes held out for validation without --val")
    ap.add_argument("--out", required=True)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--steps", "--max-steps", dest="max_steps", type=int,
                    help="a step budget (the schedule spans it; with --minutes, whichever ends first); needed "
                         "data-parallel (torchrun --nproc-per-node N -m grounding.train ...), the global batch kept")
    ap.add_argument("--seed", type=int, default=TrainConfig.seed)
    ap.add_argument("--batch", type=int, default=TrainConfig.batch)
    ap.add_argument("--natural", action="store_true", help="natural class frequencies (default: balanced)")
    ap.add_argument("--eval-every", type=int, default=TrainConfig.eval_every, metavar="STEPS",
                    help=f"steps between validations, log lines and checkpoints (default {TrainConfig.eval_every})")
    ap.add_argument("--config", default="{}", help='model config overrides as JSON, e.g. \'{"depth": false}\'')
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--init", metavar="CHECKPOINT", help="start from this grounder's weights and config (fine-tuning)")
    ap.add_argument("--no-augment", action="store_true", help="no colour / camera-turn augmentation")
    ap.add_argument("--object-colour", type=float, default=TrainConfig.object_colour, metavar="P",
                    help="probability that an object gets a colour of its own in a training batch (default 0)")
    ap.add_argument("--mix", metavar="W1,W2,...", help="with comma-separated --data: each cache's share of a batch "
                    "(e.g. 1,1 for half and half; default: by size)")
    ap.add_argument("--threads", type=int, help="torch threads (default: every core)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        overrides = json.loads(args.config)
        mix = parse_mix(args.mix)
        result = train(args.model, args.data, args.out, args.val, args.minutes,
                       TrainConfig(batch=args.batch, balance=not args.natural, seed=args.seed,
                                   val_fraction=args.val_fraction, augment=not args.no_augment,
                                   object_colour=args.object_colour, eval_every=args.eval_every, mix=mix), overrides,
                       args.resume, not args.no_progress, args.max_steps, args.threads, args.init)
    except (DatasetError, ValueError, TypeError) as err:
        return fail(err)
    return publish(json.dumps(result))


if __name__ == "__main__":
    sys.exit(main())
