"""The parts head: a small network that revises some of the grounder's atom probabilities from what
`grounding.refine` saw of each argument's colour part.

The grounder decides from 64-px frames; the refinement already finds each object's colour part in the
cameras' own 128-px depth and colour (`grounding.refine.Parts.shapes`: its box, its heights above the
table plane, its size). Those heights are what several predicates are about: a pressed button's cap
stands 1.2 cm lower than a raised one (`open`), a block on another starts where the other ends (`on`,
`above`, `clear`, `ground`), which a 64-px frame barely resolves. The head reads, for each atom of its
predicates, the grounder's logit, the predicate, and for each argument its part's shape, where the
grounder located it and its PDDL type, plus for pairs how the two parts stand to each other; it adds a
correction to the logit (`PartsHead.forward`). It is fitted after the grounder, on a split of its own
(like calibration: the grounder's logits on its own training episodes are overconfident), in seconds:

    python -m grounding.parts_head grounding/checkpoints/grounder.safetensors \\
        --data data/cache/demos-fit-64-440 --frames data/cache/demos-fit-128-440 --every 2 --epochs 24
    # -> grounding/checkpoints/grounder.head.safetensors (+ .json), beside the grounder

It sees only the grounder's outputs and the refinement's measurements (images, calibration, reference
images, the objects' PDDL types): no masks, no poses; true atoms only as the fit's labels.
`grounding.grounder.load_grounder` uses the head saved beside a checkpoint (`head_path`), which must
have been fitted to that checkpoint (its sha256 is in the head's metadata).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from torch import nn

from grounding.refine import SHAPE_FIELDS

FORMAT = "tampil-parts-head"
PREDICATES = ("open", "on", "above", "clear", "ground", "holding", "empty")
"""The predicates the head revises by default: the ones about heights, contact and containment but
`in` (on validation scenes revising it cost more than it bought); left/right/front/behind are read off
the refined centres by `grounding.consistency`'s geometry rule."""
_OBJECT = ("found", "high", "low", "top", "bottom", "width_x", "width_y", "log_points", "above_table",
           "located_height", "shift")
_PAIR = ("both_found", "low_minus_high", "bottom_minus_top", "distance", "outside_second", "outside_first")


@lru_cache(maxsize=1)
def types() -> tuple[str, ...]:
    """The tabletop domain's object types that no other type derives from (each argument's one-hot)."""
    from planner.pddl import load_domain
    declared = load_domain("tabletop").types
    parents = set(declared.values())
    return tuple(sorted(t for t in declared if t not in parents and t != "object"))


@dataclass(frozen=True)
class HeadConfig:
    predicates: tuple[str, ...] = PREDICATES
    hidden: int = 128
    members: int = 5          # networks fitted from different seeds, their corrections averaged
    epochs: int = 30
    batch: int = 512
    lr: float = 1e-3
    weight_decay: float = 1e-3
    seed: int = 0

    def __post_init__(self):
        from grounding.atoms import predicates
        unknown = [p for p in self.predicates if p not in predicates()]
        if unknown or not self.predicates:
            raise ValueError(f"HeadConfig.predicates: unknown {unknown}; known: {', '.join(predicates())}")
        if min(self.hidden, self.members, self.epochs, self.batch) < 1 or not self.lr > 0 or self.weight_decay < 0:
            raise ValueError("HeadConfig: hidden, members, epochs and batch at least 1, lr positive, weight_decay >= 0")

    @property
    def width(self) -> int:
        """Features a row: logit, predicate one-hot, two arguments, the pair."""
        return 1 + len(self.predicates) + 2 * (len(_OBJECT) + len(types())) + len(_PAIR)


def features(config: HeadConfig, p: np.ndarray, predicate: np.ndarray, args: np.ndarray, shapes: np.ndarray,
             located_height: np.ndarray, kinds: np.ndarray) -> np.ndarray:
    """(A, config.width) float32 rows: `p` (A,) the grounder's probabilities, `predicate` (A,) indices into
    `config.predicates`, `args` (A, 2) object slots (-1: none); per object slot: `shapes` (n,
    len(SHAPE_FIELDS)) (`grounding.refine.Parts`, NaN where no part), `located_height` (n,) the located
    centre's height above the table (m), `kinds` (n,) indices into `types()`."""
    f = {k: i for i, k in enumerate(SHAPE_FIELDS)}
    p = np.clip(np.asarray(p, np.float64), 1e-4, 1 - 1e-4)
    A, T = len(p), len(types())
    found = np.isfinite(shapes[:, f["x_lo"]])
    s = np.nan_to_num(shapes)
    obj = np.zeros((len(shapes), len(_OBJECT) + T))
    obj[:, :len(_OBJECT)] = np.stack([
        found, s[:, f["high"]], s[:, f["low"]], s[:, f["top"]], s[:, f["bottom"]],
        s[:, f["x_hi"]] - s[:, f["x_lo"]], s[:, f["y_hi"]] - s[:, f["y_lo"]], s[:, f["log_points"]],
        s[:, f["above_table"]], np.nan_to_num(located_height), s[:, f["shift"]]], 1)
    obj[np.arange(len(shapes)), len(_OBJECT) + np.asarray(kinds, int)] = 1.0
    obj = np.vstack([obj, np.zeros((1, obj.shape[1]))])         # slot -1: a missing argument, zero-filled
    a, b = np.asarray(args, int)[:, 0], np.asarray(args, int)[:, 1]
    mid = np.stack([(s[:, f["x_lo"]] + s[:, f["x_hi"]]) / 2, (s[:, f["y_lo"]] + s[:, f["y_hi"]]) / 2], 1)
    half = np.stack([s[:, f["x_hi"]] - s[:, f["x_lo"]], s[:, f["y_hi"]] - s[:, f["y_lo"]]], 1) / 2
    pair = np.zeros((A, len(_PAIR)))
    both = (a >= 0) & (b >= 0)
    both[both] = found[a[both]] & found[b[both]]
    i, j = a[both], b[both]
    pair[both, 0] = 1.0
    pair[both, 1] = s[i, f["low"]] - s[j, f["high"]]
    pair[both, 2] = s[i, f["bottom"]] - s[j, f["top"]]
    pair[both, 3] = np.linalg.norm(mid[i] - mid[j], axis=1)
    pair[both, 4] = (np.abs(mid[i] - mid[j]) - half[j]).max(1)
    pair[both, 5] = (np.abs(mid[j] - mid[i]) - half[i]).max(1)
    onehot = np.zeros((A, len(config.predicates)))
    onehot[np.arange(A), np.asarray(predicate, int)] = 1.0
    x = np.hstack([np.log(p / (1 - p))[:, None], onehot, obj[a], obj[b], pair])
    return x.astype(np.float32)


class PartsHead(nn.Module):
    """logit(p) + the mean of `config.members` MLPs of the standardised features: the grounder's logit
    corrected (`features`' rows)."""

    def __init__(self, config: HeadConfig = HeadConfig()):
        super().__init__()
        self.config = config
        h = config.hidden
        self.members = nn.ModuleList(
            nn.Sequential(nn.Linear(config.width, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 1))
            for _ in range(config.members))
        self.register_buffer("mean", torch.zeros(config.width))
        self.register_buffer("scale", torch.ones(config.width))

    def correction(self, x: torch.Tensor, member: int | None = None) -> torch.Tensor:
        """The logit correction of rows `x`: one member's, or (None) the members' mean."""
        z = (x - self.mean) / self.scale
        nets = self.members if member is None else [self.members[member]]
        return torch.stack([net(z).squeeze(-1) for net in nets]).mean(0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, 0] + self.correction(x)

    @torch.no_grad()
    def probabilities(self, x: np.ndarray) -> np.ndarray:
        return torch.sigmoid(self(torch.as_tensor(x, dtype=torch.float32))).numpy() if len(x) else np.zeros(0)

    def revise_state(self, probabilities: Mapping, objects: Mapping[str, str], parts) -> dict:
        """{Atom: p} of one observation with this head's predicates revised: `objects` name -> PDDL type
        in slot order, `parts` the `grounding.refine.Parts` of the grounder's located centres."""
        names = list(objects)
        slot = {n: i for i, n in enumerate(names)}
        which = [a for a in probabilities if a.name in self.config.predicates]
        if not which:
            return dict(probabilities)
        pred = np.array([self.config.predicates.index(a.name) for a in which])
        args = np.array([[slot[x] for x in a.args] + [-1] * (2 - len(a.args)) for a in which])
        unknown = sorted({objects[n] for n in names} - set(types()))
        if unknown:
            raise ValueError(f"parts head: object type(s) {', '.join(unknown)} not among the domain's {', '.join(types())}")
        kinds = np.array([types().index(objects[n]) for n in names])
        x = features(self.config, np.array([probabilities[a] for a in which]), pred, args, parts.shapes,
                     parts.centres[:, 2] - parts.table, kinds)
        return {**probabilities, **dict(zip(which, map(float, self.probabilities(x))))}


def cached_features(config: HeadConfig, s: Mapping[str, np.ndarray], parts, cache) -> tuple[np.ndarray, np.ndarray]:
    """(rows, features) of the score rows `s` (`grounding.evaluate.score` over frame cache `cache`)
    whose predicate is one of `config.predicates`: row indices into `s` and their `features`, from
    `parts` (`grounding.refine.refine_cached` of the same observations; heights from its unrefined
    `located`, `s["located"]`)."""
    from grounding.atoms import predicates
    from planner import Atom
    own = {predicates().index(p): k for k, p in enumerate(config.predicates)}
    wanted = np.isin(s["pred"], list(own))
    rows_out, x_out = [], []
    bounds = np.flatnonzero(np.diff(s["obs"])) + 1
    templates = {}
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(s["p"])]):
        rows = lo + np.flatnonzero(wanted[lo:hi])
        if not len(rows):
            continue
        m = int(s["obs"][lo])
        e = cache.episode_of(m)
        if e not in templates:
            ep = cache.episodes[e]
            slot = {o: i for i, o in enumerate(ep["objects"])}
            parsed = [Atom.parse(a).args for a in ep["atoms"]]
            args = np.array([[slot[x] for x in a] + [-1] * (2 - len(a)) for a in parsed]).reshape(-1, 2)
            templates[e] = (len(ep["objects"]), args, np.array([types().index(t) for t in ep["types"]]))
        n, args, kinds = templates[e]
        table = parts.table[m]
        x = features(config, s["p"][rows], [own[k] for k in s["pred"][rows]], args[s["atom"][rows]],
                     parts.shapes[m, :n], s["located"][m, :n, 2] - table, kinds)
        rows_out.append(rows)
        x_out.append(x)
    if not rows_out:
        return np.zeros(0, int), np.zeros((0, config.width), np.float32)
    return np.concatenate(rows_out), np.concatenate(x_out)


def revise_scores(head: PartsHead, s: Mapping[str, np.ndarray], parts, cache) -> np.ndarray:
    """`s["p"]` with the head's predicates revised (`cached_features`)."""
    rows, x = cached_features(head.config, s, parts, cache)
    p = np.array(s["p"], np.float64)
    p[rows] = head.probabilities(x)
    return p


def fit(x: np.ndarray, y: np.ndarray, config: HeadConfig = HeadConfig(), progress: bool = False) -> PartsHead:
    """A head fitted to features `x` (A, width) and truths `y` (A,): each member on its own by binary
    cross-entropy of the logit it corrects (AdamW, `config.epochs` passes in shuffled batches; member k
    initialised and shuffled from seed `config.seed + k`)."""
    from tqdm import tqdm
    torch.manual_seed(config.seed)
    head = PartsHead(config)
    x = torch.as_tensor(x, dtype=torch.float32)
    y = torch.as_tensor(y, dtype=torch.float32)
    if len(x):
        head.mean.copy_(x.mean(0))
        head.scale.copy_(x.std(0).clamp_min(1e-6))
        head.mean[0], head.scale[0] = 0.0, 1.0                   # the logit stays a logit
    head.train()
    bar = tqdm(total=config.members * config.epochs, desc="parts head", disable=not progress)
    for k, net in enumerate(head.members):
        torch.manual_seed(config.seed + k)
        for layer in net:
            if isinstance(layer, nn.Linear):
                layer.reset_parameters()
        opt = torch.optim.AdamW(net.parameters(), config.lr, weight_decay=config.weight_decay)
        g = torch.Generator().manual_seed(config.seed + k)
        for _ in range(config.epochs):
            for batch in torch.randperm(len(x), generator=g).split(config.batch):
                loss = nn.functional.binary_cross_entropy_with_logits(x[batch, 0] + head.correction(x[batch], k), y[batch])
                opt.zero_grad()
                loss.backward()
                opt.step()
            bar.update()
    bar.close()
    return head.eval()


def sha256_16(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def head_path(checkpoint: str | Path) -> Path:
    """Where the head of grounder `checkpoint` lies: beside it, `NAME.head.safetensors`."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.stem + ".head.safetensors")


def save(path: str | Path, head: PartsHead, extra: dict) -> None:
    from grounding import checkpoint
    checkpoint.write(path, head.state_dict(), {"format": FORMAT, "config": json.dumps(asdict(head.config)),
                                               "extra": json.dumps(extra)})


def load(path: str | Path, grounder: str | Path | None = None) -> PartsHead:
    """A head from `path` (DatasetError naming the file when it is not one, or, with `grounder`, when it
    was fitted to another grounder checkpoint)."""
    from grounding import checkpoint
    from sim.dataset import DatasetError
    state, meta = checkpoint.read(path, what="parts head")
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{path}: not a tampil parts head (metadata {sorted(meta)})")
    try:
        raw = json.loads(meta["config"])
        config = HeadConfig(**{**raw, "predicates": tuple(raw["predicates"])})
        head = PartsHead(config)
        head.load_state_dict(state)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise DatasetError(f"{path}: a parts head whose config or weights do not fit: {err}") from None
    fitted_to = json.loads(meta.get("extra", "{}")).get("grounder_sha256_16")
    if grounder is not None and fitted_to != sha256_16(grounder):
        raise DatasetError(f"{path}: fitted to grounder sha256 {fitted_to}, not to {grounder} ({sha256_16(grounder)})")
    return head.eval()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m grounding.parts_head", description=__doc__.split("\n\n")[0])
    ap.add_argument("grounder", help="the grounder checkpoint whose probabilities the head revises")
    ap.add_argument("--data", required=True, help="a frame cache of the fit split (python -m grounding.data)")
    ap.add_argument("--frames", required=True, help="the same episodes at the cameras' own resolution (--size 128)")
    ap.add_argument("--out", help="the head (default: beside the grounder, NAME.head.safetensors)")
    ap.add_argument("--predicates", default=",".join(PREDICATES), help="comma-separated predicates it revises")
    ap.add_argument("--every", type=int, default=1, help="fit on every N-th observation of the split (default 1: all)")
    ap.add_argument("--epochs", type=int, default=HeadConfig.epochs)
    ap.add_argument("--hidden", type=int, default=HeadConfig.hidden)
    ap.add_argument("--members", type=int, default=HeadConfig.members)
    ap.add_argument("--seed", type=int, default=HeadConfig.seed)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args(argv)
    from grounding.data import FrameCache
    from grounding.evaluate import score
    from grounding.refine import RefineConfig, refine_cached
    from grounding.train import load_checkpoint
    from sim.dataset import DatasetError
    if args.threads:
        torch.set_num_threads(args.threads)
    start = time.time()
    try:
        config = HeadConfig(tuple(p.strip() for p in args.predicates.split(",") if p.strip()), args.hidden,
                            args.members, args.epochs, seed=args.seed)
        if args.every < 1:
            raise ValueError("--every: at least 1")
        model, _ = load_checkpoint(args.grounder)
        cache, frames = FrameCache(args.data), FrameCache(args.frames)
        s = score(model, cache, index=np.arange(0, len(cache), args.every))   # the rest stays unscored (NaN)
        parts = refine_cached(frames, s["located"], cache, RefineConfig(), progress=True)
    except (DatasetError, OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    measured = time.time()
    rows, x = cached_features(config, s, parts, cache)
    head = fit(x, s["y"][rows] > 0.5, config, progress=True)
    out = Path(args.out) if args.out else head_path(args.grounder)
    seconds = time.time() - start
    extra = {"grounder": str(args.grounder), "grounder_sha256_16": sha256_16(args.grounder), "data": args.data,
             "frames": args.frames, "atoms": int(len(rows)), "observations": int(len(np.unique(s["obs"]))),
             "seconds": round(seconds, 1), "seconds_scoring_and_refining": round(measured - start, 1),
             "command": "python -m grounding.parts_head " + " ".join(argv if argv is not None else sys.argv[1:])}
    save(out, head, extra)
    from sim.scene import atomic_write_text
    atomic_write_text(out.with_suffix(".json"), json.dumps({**extra, "config": asdict(config)}, indent=1) + "\n")
    print(f"wrote {out} ({len(rows)} atoms of {extra['observations']} observations, {seconds:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
