"""Fitting the parts head (`grounding.parts_head`) of a grounder, on a split of its own, in seconds:

    python -m grounding.train.fit_head grounding/checkpoints/grounder.safetensors \\
        --data data/cache/demos-fit-64-440 --frames data/cache/demos-fit-128-440 --every 2 --epochs 24
    # -> grounding/checkpoints/grounder.head.safetensors (+ its card .json), beside the grounder

Features come from the grounder's scores over a frame cache (`grounding.evaluate.metrics.score`) and the
refinement of the same observations (`grounding.refine.refine_cached`); true atoms are only the fit's labels.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from torch import nn

from grounding.parts_head import FORMAT, PREDICATES, HeadConfig, PartsHead, features, head_path, sha256_16, types
from grounding.refine import RefineConfig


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
        n, args, type_ids = templates[e]
        table = parts.table[m]
        x = features(config, s["p"][rows], [own[k] for k in s["pred"][rows]], args[s["atom"][rows]],
                     parts.shapes[m, :n], s["located"][m, :n, 2] - table, type_ids)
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


def save(path: str | Path, head: PartsHead, extra: dict, card: dict | None = None) -> None:
    """Write `head` atomically (with `card` beside it when given, `common.checkpoints.write_card`)."""
    from common import checkpoints
    checkpoints.write(path, head.state_dict(), {"format": FORMAT, "config": json.dumps(asdict(head.config)),
                                                "extra": json.dumps(extra)}, card=card)


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m grounding.train.fit_head")
    ap.add_argument("grounder", help="the grounder checkpoint whose probabilities the head revises")
    ap.add_argument("--data", required=True, help="a frame cache of the fit split (python -m grounding.train.cache; several: comma-separated)")
    ap.add_argument("--frames", required=True, help="the same episodes at the cameras' own resolution (--size 128), in the same order")
    ap.add_argument("--out", help="the head (default: beside the grounder, NAME.head.safetensors)")
    ap.add_argument("--predicates", default=",".join(PREDICATES), help="comma-separated predicates it revises")
    ap.add_argument("--every", type=int, default=1, help="fit on every N-th observation of the split (default 1: all)")
    ap.add_argument("--epochs", type=int, default=HeadConfig.epochs)
    ap.add_argument("--hidden", type=int, default=HeadConfig.hidden)
    ap.add_argument("--members", type=int, default=HeadConfig.members)
    ap.add_argument("--seed", type=int, default=HeadConfig.seed)
    ap.add_argument("--search", type=float, default=RefineConfig.search,
                    help="m: the refinement's wider search for objects found nowhere near where they were located "
                         "(grounding.refine.RefineConfig.search; 0: none); the grounder refines as its head was fitted")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args(argv)
    from grounding.evaluate.metrics import score
    from grounding.models import load_checkpoint
    from grounding.refine import refine_cached
    from grounding.train.cache import open_caches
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
        cache, frames = open_caches(args.data), open_caches(args.frames)
        s = score(model, cache, index=np.arange(0, len(cache), args.every))   # the rest stays unscored (NaN)
        refine = RefineConfig(search=args.search)
        parts = refine_cached(frames, s["located"], cache, refine, progress=True)
    except (DatasetError, OSError, ValueError) as err:
        return fail(err)
    measured = time.time()
    rows, x = cached_features(config, s, parts, cache)
    head = fit(x, s["y"][rows] > 0.5, config, progress=True)
    out = Path(args.out) if args.out else head_path(args.grounder)
    seconds = time.time() - start
    extra = {"grounder": str(args.grounder), "grounder_sha256_16": sha256_16(args.grounder), "data": args.data,
             "frames": args.frames, "refine": asdict(refine), "atoms": int(len(rows)), "observations": int(len(np.unique(s["obs"]))),
             "seconds": round(seconds, 1), "seconds_scoring_and_refining": round(measured - start, 1),
             "command": "python -m grounding.train.fit_head " + " ".join(argv if argv is not None else sys.argv[1:])}
    save(out, head, extra, card={**extra, "config": asdict(config)})
    print(f"wrote {out} ({len(rows)} atoms of {extra['observations']} observations, {seconds:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
