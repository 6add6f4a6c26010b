"""Training the fine stage (`policy.fine`): its caches, training, evaluation and installation.

    python -m policy.train.fine build data/cache/demos-train-64-495 --out data/fine/demos-train
    python -m policy.train.fine train data/fine/demos-train,data/fine/dagger3-train --out runs/fine --minutes 40
    python -m policy.train.fine evaluate runs/fine/best.safetensors --policy policy/checkpoints/policy.safetensors \
        --data data/fine/demos-test --out out/fine

A fine cache (`build`) holds the first-keypoint observations of a frame cache's episodes at the
dataset's own resolution (read from its episode files): rgb (M, C, S, S, 3) uint8, depth (M, C, S, S)
uint16 mm, K (M, C, 3, 3), X_WC (M, C, 4, 4), keypoint (M, 8), action (M,), references (M, 2, R, R, 3),
count (M,), episode (M,), task names and the frame cache's observation index `frame` (M,) (so the
coarse policy can be run on the same observation); `index.json` is written last.
"""
from __future__ import annotations

from policy import DEFAULT_CHECKPOINT, DEFAULT_FINE

from common.cli import command_parser

from common.report import fail

from common.training import Run

import dataclasses
import json
import math
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from common.files import atomic_npy, read_json
from policy.fine import FORMAT, FINE_ACTIONS, FineConfig, FineNet, context_map, load_checkpoint, save_checkpoint, windows
from policy.model import actions, rotation_error_deg
from sim.dataset import DatasetError

INDEX = "index.json"


@dataclass(frozen=True)
class FineTrainConfig:
    batch: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    translation_weight: float = 10.0    # L1 (m) summed over x y z
    rotation_weight: float = 1.0        # squared error over the rotation matrix's entries
    heat_weight: float = 0.1            # KL of the heat map to the cells nearest the keypoint
    heat_sigma: float = 0.01            # m
    eval_every: int = 200
    val_fraction: float = 0.1           # episodes held out, per task
    seed: int = 0

    def __post_init__(self):
        if self.batch < 1 or self.lr <= 0 or self.eval_every < 1 or not 0 <= self.val_fraction < 1:
            raise ValueError("FineTrainConfig: batch >= 1, lr > 0, eval_every >= 1, val_fraction in [0, 1)")


def random_rotation(rng: np.random.Generator, sigma_deg: float, max_deg: float) -> np.ndarray:
    """A rotation about a uniformly random axis by a normal angle (sigma_deg, clipped at max_deg)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = math.radians(min(abs(rng.normal(0.0, sigma_deg)), max_deg)) if sigma_deg > 0 else 0.0
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


class FineCache:
    """A built fine cache (see the module doc), its arrays memory-mapped."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        index = self.path / INDEX
        if not index.is_file():
            raise DatasetError(f"{self.path}: no fine cache here (python -m policy.train.fine build)")
        self.index = read_json(index, DatasetError)
        if self.index.get("format") != FORMAT:
            raise DatasetError(f"{index}: not a fine cache (format {self.index.get('format')!r})")
        self.arrays = {}
        for name in self.index["arrays"]:
            try:
                self.arrays[name] = np.load(self.path / f"{name}.npy", mmap_mode="r")
            except (OSError, ValueError) as err:
                raise DatasetError(f"{self.path / (name + '.npy')}: unreadable: {err}") from None
        self.cameras = tuple(self.index["cameras"])
        self.size = int(self.index["size"])

    def __len__(self) -> int:
        return len(self.arrays["keypoint"])


def build_cache(frames: str | Path, out: str | Path, actions_: tuple[str, ...] = FINE_ACTIONS,
                progress: bool = True) -> Path:
    """The first keypoints (of `actions_`) of every episode of frame cache `frames`, read at the
    dataset's resolution from the episode files it was built from (its index's `source`)."""
    from tqdm import tqdm

    from grounding.train.cache import FrameCache
    from policy.train.trainer import policy_samples
    from sim.dataset import EpisodeFile
    cache = FrameCache(frames)
    out = Path(out)
    if (out / INDEX).is_file():
        return out
    source = Path(json.loads((Path(frames) / "index.json").read_text())["source"])
    names = actions()
    keep = np.array([names.index(a) for a in actions_])
    s = policy_samples(cache)
    sel = np.flatnonzero((s.step == 0) & s.at_keypoint & ~s.done & np.isin(s.action, keep))
    sel = sel[np.argsort(s.observation[sel], kind="stable")]
    cams = tuple(cache.config.cameras)
    refs_all = cache.array("references")
    kp_all = cache.array("keypoint")
    rows: dict[str, list] = {k: [] for k in ("rgb", "depth", "K", "X_WC", "keypoint", "action", "references",
                                             "count", "episode", "frame")}
    size = None
    by_episode: dict[int, list[int]] = {}
    for r in sel:
        by_episode.setdefault(int(s.episode[r]), []).append(int(r))
    for e, rs in tqdm(sorted(by_episode.items()), disable=not progress, desc="fine cache"):
        info = cache.episodes[e]
        path = source / info["path"]
        with EpisodeFile(path) as ep:
            for r in rs:
                t = int(s.observation[r]) - info["start"]
                ims = [ep.camera(t, c) for c in cams]
                if size is None:
                    size = ims[0].rgb.shape[0]
                if any(im.rgb.shape[:2] != (size, size) for im in ims):
                    raise DatasetError(f"{path}: cameras at another resolution than {size} px")
                rows["rgb"].append(np.stack([im.rgb for im in ims]))
                rows["depth"].append(np.stack([np.round(im.depth * 1000).clip(0, 65535).astype(np.uint16) for im in ims]))
                rows["K"].append(np.stack([im.K for im in ims]).astype(np.float32))
                rows["X_WC"].append(np.stack([im.X_WC for im in ims]).astype(np.float32))
                slots = s.slots[r]
                n = 1 + int(slots[1] >= 0)
                ref = np.zeros((2, *refs_all.shape[2:]), np.uint8)
                ref[:n] = refs_all[e][slots[:n]]
                rows["references"].append(ref)
                rows["count"].append(n)
                rows["keypoint"].append(np.asarray(kp_all[s.observation[r]], np.float32))
                rows["action"].append(int(s.action[r]))
                rows["episode"].append(e)
                rows["frame"].append(int(s.observation[r]))
    if not sel.size:
        raise DatasetError(f"{frames}: no first keypoints of {', '.join(actions_)}")
    out.mkdir(parents=True, exist_ok=True)
    for k, v in rows.items():
        atomic_npy(out / f"{k}.npy", np.asarray(v))
    tasks = [cache.episodes[e]["task"] for e in rows["episode"]]
    from common.files import atomic_write_text
    atomic_write_text(out / INDEX, json.dumps({"format": FORMAT, "frames": str(frames), "source": str(source),
                                               "cameras": list(cams), "size": int(size), "tasks": tasks,
                                               "arrays": list(rows), "actions": list(actions_)}, indent=1))
    return out


class FineBatches:
    """Samples of fine caches as model inputs: a coarse keypoint drawn around the true one
    (`rng`), or given (`coarse`: positions (B, 3) and rotations (B, 3, 3))."""

    def __init__(self, caches: list[FineCache], config: FineConfig):
        for c in caches:
            if c.size != config.size:
                raise DatasetError(f"{c.path}: images at {c.size} px, the fine stage reads {config.size} px")
            missing = [k for k in config.cameras if k not in c.cameras]
            if missing:
                raise DatasetError(f"{c.path}: no camera {', '.join(missing)}")
        self.caches, self.config = caches, config
        self.where = np.concatenate([np.column_stack([np.full(len(c), i), np.arange(len(c))])
                                     for i, c in enumerate(caches)]).astype(np.int64)
        self.action = np.concatenate([np.asarray(c.arrays["action"], np.int64) for c in caches])
        self.task = sum((list(c.index["tasks"]) for c in caches), [])
        self.episode = np.concatenate([np.asarray(c.arrays["episode"]) + 100_000 * i for i, c in enumerate(caches)])
        self.step = np.concatenate([np.asarray(c.arrays["step"], np.int64) if "step" in c.arrays
                                    else np.zeros(len(c), np.int64) for c in caches])
        if (self.step >= config.steps).any():
            first = next(c for c in caches if "step" in c.arrays and (np.asarray(c.arrays["step"]) >= config.steps).any())
            raise DatasetError(f"{first.path}: samples of keypoints after the first; the stage knows "
                               f"{config.steps} (train it with --steps 2)")

    def __len__(self) -> int:
        return len(self.where)

    def get(self, idx: np.ndarray, rng: np.random.Generator | None = None, coarse=None,
            augment: bool = False) -> tuple[dict, dict]:
        """(inputs of `FineNet.forward`, targets: delta (B, 3) keypoint - p, rotation (B, 3, 3), p)."""
        from sim.keypoint import quaternion_to_matrix
        c = self.config
        out = {k: [] for k in ("inputs", "rel", "references", "count", "rotation", "p", "context")}
        kps = []
        for j, i in enumerate(idx):
            ci, r = self.where[i]
            a = self.caches[ci].arrays
            cam = [self.caches[ci].cameras.index(k) for k in c.cameras]
            kp = np.asarray(a["keypoint"][r], float)
            R_true = quaternion_to_matrix(kp[3:7])
            if coarse is not None:
                p, R0 = np.asarray(coarse[0][j], float), np.asarray(coarse[1][j], float)
            else:
                if rng is None:
                    raise ValueError("FineBatches.get: a generator for the coarse keypoints, or the keypoints")
                n = rng.normal(0.0, c.noise, 3) if c.noise > 0 else np.zeros(3)
                norm = np.linalg.norm(n)
                p = kp[:3] + (n * c.noise_max / norm if norm > c.noise_max else n)
                R0 = random_rotation(rng, c.rotation_noise_deg, c.rotation_noise_max) @ R_true
            frames = [(a["rgb"][r, k], a["depth"][r, k], np.asarray(a["K"][r, k], float), np.asarray(a["X_WC"][r, k], float))
                      for k in cam]
            x, rel = windows(frames, p, c)
            if c.context:
                k = self.caches[ci].cameras.index(c.context)
                ctx = context_map(a["rgb"][r, k], a["depth"][r, k], np.asarray(a["K"][r, k], float), c.window, c.scale)
            if augment:                                  # colour jitter (training)
                gain, shift = rng.uniform(0.85, 1.15), rng.uniform(-0.05, 0.05)
                x[:, :3] = np.clip(x[:, :3] * gain + shift, 0, 1)
                if c.context:
                    ctx[:3] = np.clip(ctx[:3] * gain + shift, 0, 1)
            if c.context:
                out["context"].append(ctx)
            out["inputs"].append(x)
            out["rel"].append(rel)
            out["references"].append(np.asarray(a["references"][r]).transpose(0, 3, 1, 2) / 255.0)
            out["count"].append(int(a["count"][r]))
            out["rotation"].append(R0)
            out["p"].append(p)
            kps.append((kp, R_true))
        inputs = {"inputs": torch.from_numpy(np.stack(out["inputs"])),
                  "rel": torch.from_numpy(np.stack(out["rel"])),
                  "action": torch.from_numpy(self.action[idx]),
                  "references": torch.from_numpy(np.stack(out["references"]).astype(np.float32)),
                  "count": torch.tensor(out["count"]),
                  "rotation": torch.from_numpy(np.stack(out["rotation"]).astype(np.float32))}
        if c.context:
            inputs["context"] = torch.from_numpy(np.stack(out["context"]))
        if c.steps > 1:
            inputs["step"] = torch.from_numpy(self.step[idx])
        targets = {"delta": torch.from_numpy(np.stack([k[0][:3] - p for k, p in zip(kps, out["p"])]).astype(np.float32)),
                   "rotation": torch.from_numpy(np.stack([k[1] for k in kps]).astype(np.float32)),
                   "p": torch.from_numpy(np.stack(out["p"]).astype(np.float32))}
        return inputs, targets


def losses(out: dict, t: dict, cfg: FineTrainConfig) -> dict[str, torch.Tensor]:
    """Per-sample (B,) loss terms and their weighted sum "loss"."""
    from policy.train.trainer import heat_target
    terms = {"translation": (out["delta"] - t["delta"]).abs().sum(-1),
             "rotation": ((out["rotation"] - t["rotation"]) ** 2).sum((-1, -2))}
    if cfg.heat_weight > 0:
        target = heat_target(out["cells"], out["cells_valid"], t["delta"], cfg.heat_sigma).flatten(1)
        h = out["heat"].flatten(1)
        kl = (target * (target.clamp_min(1e-12).log() - h.clamp_min(1e-12).log())).sum(-1)
        terms["heat"] = kl * out["cells_valid"].flatten(1).any(-1)
    else:
        terms["heat"] = torch.zeros_like(terms["translation"])
    terms["loss"] = (cfg.translation_weight * terms["translation"] + cfg.rotation_weight * terms["rotation"]
                     + cfg.heat_weight * terms["heat"])
    return terms


def split(batches: FineBatches, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) sample indices: `fraction` of each task's episodes held out."""
    from grounding.train.trainer import hold_out
    held = hold_out(sorted(set(zip(batches.episode.tolist(), batches.task))), fraction, seed)
    val = np.isin(batches.episode, held)
    return np.flatnonzero(~val), np.flatnonzero(val)


def train(data: str, out: str | Path, minutes: float, config: FineTrainConfig = FineTrainConfig(),
          model: FineConfig = FineConfig(), progress: bool = True, max_steps: int | None = None,
          threads: int | None = None, resume: bool = True, command: str | None = None,
          init: str | Path | None = None) -> dict:
    """Train (or resume) a fine stage on fine caches `data` (comma-separated) for `minutes` (cosine
    learning rate over the budget); atomic checkpoints last/best.safetensors (with `command` and
    the budget in their metadata), log.csv. `init`: a stage of the same architecture whose weights
    it starts from (a one-step stage into a two-step one: the step embedding starts at zero)."""
    run = Run(out, minutes, max_steps, threads, resume)
    device, last, state, resuming = run.device, run.last, run.state, run.resuming
    if resuming:
        net, info = load_checkpoint(last, device)
        state.update(info.get("state", {}))
        config = FineTrainConfig(**info["train"])
        model = net.config
    batches = FineBatches([FineCache(p) for p in str(data).split(",") if p], model)
    if not resuming:
        if model.steps > 1 and not model.descents:      # every action the data shows after its approach
            names = actions()
            model = dataclasses.replace(model, descents=tuple(sorted({names[a] for a in batches.action[batches.step == 1]})))
        torch.manual_seed(config.seed)
        net = FineNet(model).to(device)
        if init is not None:
            net0, _ = load_checkpoint(init, device)
            shape = ("cameras", "size", "window", "dim", "width", "context")
            if any(getattr(net0.config, k) != getattr(model, k) for k in shape):
                raise ValueError(f"--init {init}: another architecture ("
                                 + ", ".join(f"{k} {getattr(net0.config, k)!r}" for k in shape) + ")")
            missing, unexpected = net.load_state_dict(net0.state_dict(), strict=False)
            if unexpected or any(not k.startswith("step.") for k in missing):
                raise ValueError(f"--init {init}: its weights do not fit ({missing + unexpected})")
    net.train()
    pool, val = split(batches, config.val_fraction, config.seed)
    if not len(pool):
        raise DatasetError(f"{data}: no training samples")
    kinds = batches.action[pool] * 2 + batches.step[pool]                      # one group an (action, step)
    groups = [pool[kinds == k] for k in np.unique(kinds)]
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng([config.seed, 3])
    if resuming:
        run.restore(opt, rng)
    logf, writer = run.log(["step", "seconds", "lr", "loss", "translation_m", "rotation", "heat", "val_translation_cm",
                            "val_rotation_deg", "val_coarse_cm", "val_coarse_deg"], resuming) if run.main else (None, None)
    ddp = run.wrap(net)                            # what trains (DistributedDataParallel when data-parallel)
    run.start(state["seconds"])
    bar = run.bar("train fine", state["step"], progress)
    running = []

    def checkpoint(v: dict | None) -> None:
        if not run.main:
            return
        extra = {"state": {**state, "seconds": run.seconds()}, "data": str(data), "minutes": minutes,
                 "command": command}
        save_checkpoint(last, net, config, extra)
        run.save_state(opt, rng)
        if v is None:                    # no validation episodes: the latest is the best there is
            save_checkpoint(run.best, net, config, extra)
        elif state["best"] is None or v["translation_cm"] < state["best"]:
            state["best"] = v["translation_cm"]
            extra["state"]["best"] = v["translation_cm"]
            save_checkpoint(run.best, net, config, extra)

    try:
        while run.running(state["step"]):
            lr = config.lr * 0.5 * (1 + math.cos(math.pi * min(run.progress(state["step"]), 1.0)))
            for g in opt.param_groups:
                g["lr"] = lr
            idx = run.shard(np.array([rng.choice(groups[k]) for k in rng.integers(len(groups), size=config.batch)]))
            # one process augments from the sampling RNG; data-parallel ones from their own, so that
            # every process draws the same next global batch
            aug = rng if run.world == 1 else np.random.default_rng(run.seed(config.seed, 13, state["step"]))
            inputs, t = batches.get(idx, aug, augment=True)
            o = ddp(**{k: v.to(device) for k, v in inputs.items()})
            terms = losses(o, {k: v.to(device) for k, v in t.items()}, config)
            opt.zero_grad()
            terms["loss"].mean().backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            state["step"] += 1
            running.append([float(run.mean(terms[k].mean())) for k in ("loss", "translation", "rotation", "heat")])
            bar.update(1)
            if state["step"] % config.eval_every == 0:
                v = validate(net, batches, val, config.seed) if len(val) and run.main else None
                state["seconds"] = run.seconds()
                m = np.mean(running, 0)
                running = []
                if run.main:
                    writer.writerow([state["step"], round(state["seconds"], 1), f"{lr:.3g}", *np.round(m, 5),
                                 *([round(v[k], 3) for k in ("translation_cm", "rotation_deg", "coarse_cm", "coarse_deg")]
                                   if v else ["", "", "", ""])])
                logf.flush()
                checkpoint(v)
                if v:
                    bar.set_postfix(val_cm=f"{v['translation_cm']:.2f}", from_cm=f"{v['coarse_cm']:.2f}")
        v = validate(net, batches, val, config.seed) if len(val) and run.main else None
        state["seconds"] = run.seconds()
        checkpoint(v)
    finally:
        bar.close()
        if run.main:
            logf.close()
        run.close()
    return {"steps": state["step"], "seconds": state["seconds"], "best": state["best"], **(v or {})}


@torch.no_grad()
def validate(net: FineNet, batches: FineBatches, idx: np.ndarray, seed: int, batch: int = 32) -> dict:
    """Median translation (cm) and rotation (deg) errors over samples `idx`, each from a coarse
    keypoint drawn with a fixed seed, refined and as given ("coarse_*")."""
    return medians(*predict(net, batches, idx, np.random.default_rng([seed, 9]), batch=batch))


def predict(net: FineNet, batches: FineBatches, idx: np.ndarray, rng=None, coarse=None, batch: int = 32,
            passes: int = 1):
    """(refined position errors (cm), rotation errors (deg), coarse position errors, coarse rotation errors) of `idx`;
    `passes` > 1 refines again around each refined point (as `FineStage.refine`)."""
    was = net.training
    net.eval()
    device = next(net.parameters()).device
    e = [[], [], [], []]

    def run(inputs: dict) -> dict:        # a one-step stage takes later keypoints for first ones
        return net(**{k: v.to(device) for k, v in inputs.items() if k != "step" or net.config.steps > 1})
    try:
        with torch.no_grad():
            for lo in range(0, len(idx), batch):
                part = idx[lo:lo + batch]
                given = None if coarse is None else (coarse[0][lo:lo + batch], coarse[1][lo:lo + batch])
                inputs, t = batches.get(part, rng, given)
                e[2].append(100 * t["delta"].norm(dim=-1))
                e[3].append(rotation_error_deg(inputs["rotation"], t["rotation"]))
                o = run(inputs)
                for _ in range(passes - 1):
                    p = t["p"].double().numpy() + o["delta"].cpu().double().numpy()
                    inputs, t = batches.get(part, None, (p, o["rotation"].cpu().numpy()))
                    o = run(inputs)
                e[0].append(100 * (o["delta"].cpu() - t["delta"]).norm(dim=-1))
                e[1].append(rotation_error_deg(o["rotation"].cpu(), t["rotation"]))
    finally:
        net.train(was)
    return tuple(torch.cat(x).numpy() for x in e)


def medians(fine_cm, fine_deg, coarse_cm, coarse_deg) -> dict:
    return {"translation_cm": float(np.median(fine_cm)), "rotation_deg": float(np.median(fine_deg)),
            "coarse_cm": float(np.median(coarse_cm)), "coarse_deg": float(np.median(coarse_deg))}


def install(run: str | Path, test: str, policy: str | Path, to: str | Path = DEFAULT_FINE,
            command: str | None = None, only: tuple[str, ...] | None = None, why: str = "", passes: int = 1,
            only_descents: tuple[str, ...] | None = None) -> dict:
    """Write RUN/best.safetensors to `to` with its card (`to` .json): config, training, data, budget
    (its steps and minutes, and the whole run's: "run_steps", "run_minutes"),
    the command that made it and its first-keypoint errors on fine caches `test` against `policy`.
    `only`: the actions it is to refine (a subset of those it learned, `FineConfig.actions`; `why`
    says how they were chosen, for the card); `only_descents`: the same for the keypoint after the approach
    (`FineConfig.descents`, may be empty); `passes`: refinements in turn at inference (`FineConfig.passes`)."""
    import dataclasses

    run, to = Path(run), Path(to)
    best = run / "best.safetensors"
    net, info = load_checkpoint(best)
    if only is not None:
        extra_actions = [a for a in only if a not in net.config.actions]
        if extra_actions or not only:
            raise ValueError(f"--only: a non-empty subset of the actions it learned ({', '.join(net.config.actions)}); "
                             f"got {', '.join(only) or 'none'}")
        net.config = dataclasses.replace(net.config, actions=tuple(a for a in net.config.actions if a in only))
    if only_descents is not None:
        extra_actions = [a for a in only_descents if a not in net.config.descents]
        if extra_actions:
            raise ValueError(f"--only-descents: a subset of the actions it learned after the approach "
                             f"({', '.join(net.config.descents) or 'none'}); got {', '.join(extra_actions)}")
        net.config = dataclasses.replace(net.config, descents=tuple(a for a in net.config.descents if a in only_descents))
    net.config = dataclasses.replace(net.config, passes=passes)
    state = info.get("state", {})
    ran = load_checkpoint(run / "last.safetensors")[1].get("state", {}) if (run / "last.safetensors").is_file() else state
    extra = {k: v for k, v in info.items() if k != "train"}
    save_checkpoint(to, net, FineTrainConfig(**info["train"]), extra)
    result = evaluate(to, policy, test, run / "test")
    made = command or info.get("command") or (f"python -m policy.train.fine train {info.get('data')} --out {run} "
                                              f"--minutes {info.get('minutes', round(state.get('seconds', 0) / 60))}")
    card = {"command": made, "data": info.get("data"), "config": asdict(net.config), "train": info["train"],
            "steps": state.get("step"), "minutes": round(state.get("seconds", 0.0) / 60, 1),
            "run_steps": ran.get("step"), "run_minutes": round(ran.get("seconds", 0.0) / 60, 1),
            "refines": list(net.config.actions), "refines_after_approach": list(net.config.descents),
            "refines_chosen": why,
            "test": str(test), "policy": str(policy),
            "test_first_keypoint": result}
    from common.checkpoints import write_card
    return write_card(to, card)


def evaluate(checkpoint: str | Path, policy: str | Path, data: str, out: str | Path, passes: int | None = None) -> dict:
    """Per action: the coarse policy's first-keypoint errors on fine caches `data` (each built from
    a frame cache: the policy reads those frames) and the refined ones (as the policy's for an action
    the stage does not refine; `passes` refinements in turn, default the checkpoint's); writes
    results.json/md and errors.png."""
    from grounding.train.cache import open_caches
    from policy.model import load_checkpoint as load_policy
    from policy.train.trainer import Batches, TrainConfig, run_batches
    for spec in [p for p in str(data).split(",") if p]:
        fc = FineCache(spec)
        if "step" in fc.arrays and (np.asarray(fc.arrays["step"]) > 0).any():
            raise DatasetError(f"{spec}: samples after the approach (python -m policy.train.descents) have no coarse "
                               f"policy frames; evaluate first keypoints (policy.fine build), or in closed loop")
    net, _ = load_checkpoint(checkpoint)
    pnet, _ = load_policy(policy)
    names = actions()
    rows = {}
    for spec in [p for p in str(data).split(",") if p]:
        fc = FineCache(spec)
        fb = FineBatches([fc], net.config)
        pb = Batches.of(open_caches(fc.index["frames"]), pnet)
        s = pb.samples
        key = {int(m): i for i, m in enumerate(s.observation) if s.step[i] == 0 and s.at_keypoint[i] and not s.done[i]}
        prow = np.array([key[int(m)] for m in fc.arrays["frame"]])
        if (np.diff(s.observation[prow]) < 0).any():
            raise DatasetError(f"{spec}: first keypoints out of observation order (rebuild it)")
        pos, rot = [], []          # run_batches keeps the order: its batches sort by observation, as these are
        for _, o, _, _ in run_batches(pnet, pb, prow, "cpu", TrainConfig()):
            pos.append(o["position"].numpy())
            rot.append(o["rotation"].numpy())
        idx = np.arange(len(fb))
        f_cm, f_deg, c_cm, c_deg = predict(net, fb, idx, coarse=(np.concatenate(pos), np.concatenate(rot)),
                                           passes=net.config.passes if passes is None else passes)
        kept = ~np.isin(fb.action, [names.index(n) for n in net.config.actions])    # not refined: as the policy had it
        f_cm, f_deg = np.where(kept, c_cm, f_cm), np.where(kept, c_deg, f_deg)
        for i in idx:
            rows.setdefault(names[fb.action[i]], []).append((f_cm[i], f_deg[i], c_cm[i], c_deg[i]))
    result = {}
    for name, r in sorted(rows.items()):
        a = np.asarray(r)
        result[name] = {"n": len(a), "coarse_cm": float(np.median(a[:, 2])), "fine_cm": float(np.median(a[:, 0])),
                        "coarse_cm_p90": float(np.percentile(a[:, 2], 90)), "fine_cm_p90": float(np.percentile(a[:, 0], 90)),
                        "coarse_deg": float(np.median(a[:, 3])), "fine_deg": float(np.median(a[:, 1])),
                        "coarse_deg_p90": float(np.percentile(a[:, 3], 90)), "fine_deg_p90": float(np.percentile(a[:, 1], 90))}
    allr = np.concatenate([np.asarray(r) for r in rows.values()])
    result["all"] = {"n": len(allr), **{k: float(f(allr[:, j])) for k, j, f in
                                         [("coarse_cm", 2, np.median), ("fine_cm", 0, np.median),
                                          ("coarse_cm_p90", 2, lambda x: np.percentile(x, 90)),
                                          ("fine_cm_p90", 0, lambda x: np.percentile(x, 90)),
                                          ("coarse_deg", 3, np.median), ("fine_deg", 1, np.median),
                                          ("coarse_deg_p90", 3, lambda x: np.percentile(x, 90)),
                                          ("fine_deg_p90", 1, lambda x: np.percentile(x, 90))]}}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from common.files import atomic_write_text
    atomic_write_text(out / "results.json", json.dumps({"checkpoint": str(checkpoint), "policy": str(policy),
                                                        "data": str(data), "passes": passes or net.config.passes,
                                                        "actions": result}, indent=1))
    lines = ["| action | n | coarse: median cm (p90) | refined: median cm (p90) | coarse: median deg (p90) | refined: median deg (p90) |",
             "|---|---|---|---|---|---|"]
    for name, r in result.items():
        lines.append(f"| {name} | {r['n']} | {r['coarse_cm']:.2f} ({r['coarse_cm_p90']:.2f}) | {r['fine_cm']:.2f} "
                     f"({r['fine_cm_p90']:.2f}) | {r['coarse_deg']:.1f} ({r['coarse_deg_p90']:.1f}) | "
                     f"{r['fine_deg']:.1f} ({r['fine_deg_p90']:.1f}) |")
    atomic_write_text(out / "results.md", "\n".join(lines) + "\n")
    plot(result, out / "errors.png")
    return result


def plot(result: dict, path: Path) -> None:
    """Bars of the coarse and refined median first-keypoint errors per action (cm, degrees)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(result)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
    for ax, unit, label in ((axes[0], "cm", "translation (cm)"), (axes[1], "deg", "rotation (degrees)")):
        ax.bar(x - 0.2, [result[n][f"coarse_{unit}"] for n in names], 0.4, label="coarse (the policy)")
        ax.bar(x + 0.2, [result[n][f"fine_{unit}"] for n in names], 0.4, label="refined (fine stage)")
        ax.set_xticks(x, names, rotation=45, ha="right")
        ax.set_ylabel(f"median error, {label}")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend()
    fig.suptitle("First keypoint of each action: the policy's, and after the fine stage's second look")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def _names(text: str) -> tuple[str, ...]:
    """Comma-separated action names, checked (ValueError naming the unknown ones)."""
    names = tuple(a for a in text.split(",") if a)
    unknown = [a for a in names if a not in actions()]
    if unknown or not names:
        raise ValueError(f"--actions: unknown {', '.join(unknown) or '(none given)'}; known: {', '.join(actions())}")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m policy.train.fine")
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="a fine cache: the first keypoints of a frame cache's episodes at full resolution")
    b.add_argument("frames", help="a frame cache of python -m grounding.train.cache (its episode files must be where it was built)")
    b.add_argument("--out", required=True)
    b.add_argument("--actions", default=",".join(FINE_ACTIONS),
                   help=f"comma-separated actions whose first keypoints it keeps (default: {','.join(FINE_ACTIONS)})")
    b.add_argument("--no-progress", action="store_true")
    t = sub.add_parser("train", help="train (or resume) a fine stage")
    t.add_argument("data", help="comma-separated fine caches")
    t.add_argument("--out", required=True)
    t.add_argument("--minutes", type=float, default=30.0)
    t.add_argument("--seed", type=int, default=FineTrainConfig.seed)
    t.add_argument("--lr", type=float, default=FineTrainConfig.lr)
    t.add_argument("--batch", type=int, default=FineTrainConfig.batch)
    t.add_argument("--window", type=int, default=FineConfig.window)
    t.add_argument("--noise", type=float, default=FineConfig.noise, help="m: training coarse-position noise per axis")
    t.add_argument("--context", default="", help="a hand camera whose whole frame also conditions the stage (wrist)")
    t.add_argument("--steps", type=int, default=FineConfig.steps, help="2: also the keypoint after the approach (caches of policy.descents)")
    t.add_argument("--init", help="a fine stage of the same architecture to start from (warm start)")
    t.add_argument("--actions", default=",".join(FINE_ACTIONS),
                   help=f"comma-separated actions it refines (FineConfig.actions; default: {','.join(FINE_ACTIONS)})")
    t.add_argument("--threads", type=int, default=None)
    t.add_argument("--max-steps", type=int, default=None,
                   help="a step budget (needed data-parallel: torchrun --nproc-per-node N -m policy.train.fine train ...)")
    t.add_argument("--no-resume", action="store_true")
    t.add_argument("--no-progress", action="store_true")
    e = sub.add_parser("evaluate", help="first-keypoint errors: the coarse policy's, then refined")
    e.add_argument("checkpoint")
    e.add_argument("--policy", required=True, help="the coarse policy checkpoint")
    e.add_argument("--data", required=True, help="comma-separated fine caches (built from frame caches the policy reads)")
    e.add_argument("--out", required=True)
    e.add_argument("--passes", type=int, default=None, help="refinements in turn (default: the checkpoint's)")
    i = sub.add_parser("install", help="commit a run's best checkpoint as the fine stage, with its card")
    i.add_argument("run", help="a training directory of python -m policy.train.fine train")
    i.add_argument("--test", required=True, help="comma-separated fine caches of the test split")
    i.add_argument("--policy", default=str(DEFAULT_CHECKPOINT), help="the coarse policy it refines")
    i.add_argument("--to", default=str(DEFAULT_FINE))
    i.add_argument("--command", dest="made_by", help="the command that trained it (default: as the run recorded it)")
    i.add_argument("--only", help="comma-separated actions it is to refine (default: all it learned)")
    i.add_argument("--only-descents", help="comma-separated actions whose keypoint after the approach it is to refine "
                                           "(default: all it learned; '' none)")
    i.add_argument("--why", default="", help="how --only and --passes were chosen (written to the card)")
    i.add_argument("--passes", type=int, default=FineConfig.passes, help="refinements in turn at inference, each centred on the last")
    args = ap.parse_args(argv)
    try:
        if args.command == "build":
            path = build_cache(args.frames, args.out, _names(args.actions), progress=not args.no_progress)
            print(f"{path}: {len(FineCache(path))} first keypoints")
        elif args.command == "train":
            summary = train(args.data, args.out, args.minutes, FineTrainConfig(seed=args.seed, lr=args.lr, batch=args.batch),
                            FineConfig(window=args.window, noise=args.noise, context=args.context, steps=args.steps,
                                       actions=_names(args.actions)),
                            progress=not args.no_progress, max_steps=args.max_steps, threads=args.threads,
                            resume=not args.no_resume, init=args.init,
                            command="python -m policy.train.fine " + " ".join(argv if argv is not None else sys.argv[1:]))
            print(json.dumps(summary))
        elif args.command == "install":
            card = install(args.run, args.test, args.policy, args.to, args.made_by,
                           tuple(a for a in args.only.split(",") if a) if args.only is not None else None, args.why,
                           args.passes, tuple(a for a in args.only_descents.split(",") if a)
                           if args.only_descents is not None else None)
            print(f"{args.to}: {card['sha256'][:16]}, {card['steps']} steps in {card['minutes']} min")
        else:
            evaluate(args.checkpoint, args.policy, args.data, args.out, args.passes)
            print((Path(args.out) / "results.md").read_text())
    except (DatasetError, ValueError) as err:
        return fail(err)
    return 0


if __name__ == "__main__":
    sys.exit(main())
