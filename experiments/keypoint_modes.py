"""Where an action's first keypoint lies from its target, in the world's frame and in the hand's
heading frame (`policy.model.heading_frame`), and, for policies of K > 1 hypotheses, how far apart
their hypotheses are on the held-out episodes.

    python experiments/keypoint_modes.py data/cache/demos-train-64-495 --action pour \\
        [--policy runs/k2/best.safetensors ...] [--out out/keypoint_modes.md]

The offsets read the simulator's poses (labels, for analysis only). A label with two modes fixed
in one frame shows there as two tight clusters; the hypotheses of a policy trained on it split
only if its labels still scatter by more than `policy.train`'s hypothesis temperature once one
answer fits them.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail, publish

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def first_keypoints(cache, samples, action: int) -> dict[str, np.ndarray]:
    """The action's first-keypoint samples: index, label - target (m, world xyz) and the same in the
    hand's heading frame at the observation."""
    import torch
    from policy.model import heading_frame
    idx = np.flatnonzero((samples.action == action) & (samples.step == 0) & samples.at_keypoint)
    m = samples.observation[idx]
    target_slot = np.where(samples.slots[idx, 1] >= 0, samples.slots[idx, 1], samples.slots[idx, 0])
    target = np.asarray(cache.array("poses")[m])[np.arange(len(idx)), target_slot, :3, 3]
    world = np.asarray(cache.array("keypoint")[m])[:, :3] - target
    frame = heading_frame(torch.from_numpy(np.asarray(cache.array("ee_pose")[m], np.float32)[:, :3, :3])).numpy()
    return {"index": idx, "world": world, "heading": np.einsum("bji,bj->bi", frame, world)}


def clusters(xy: np.ndarray) -> str:
    """The horizontal offsets as the two clusters of their sign along the larger-spread axis."""
    axis = int(np.argmax(np.abs(xy).mean(0)))
    parts = []
    for sign in (1, -1):
        sel = np.sign(xy[:, axis]) == sign
        if sel.any():
            c = xy[sel]
            parts.append(f"{sel.sum()} at ({100 * c[:, 0].mean():+.1f}, {100 * c[:, 1].mean():+.1f}) cm, "
                         f"spread {100 * c.std(0).max():.1f} cm")
    return "; ".join(parts)


def hypothesis_gaps(checkpoint: str, cache, samples, index: np.ndarray, held_out: bool = True) -> str:
    import torch
    from grounding.train.trainer import episode_observations, held_out_episodes
    from policy.train.trainer import Batches
    from policy.model import load_checkpoint
    net, _ = load_checkpoint(checkpoint)
    held = episode_observations(cache, held_out_episodes(cache, 0.05, 0))
    idx = index[np.isin(samples.observation[index], held)] if held_out else index
    which = "held-out" if held_out else "(training and held-out)"
    if not len(idx):
        return f"{checkpoint}: no held-out samples"
    _, scene, action, step, targets = Batches.of(cache, net).get(idx)
    with torch.no_grad():
        out = net(scene, action, step)
    err = 100 * (out["position"] - targets["keypoint"][:, :3]).norm(dim=-1)
    line = f"{checkpoint} (K = {net.config.hypotheses}): {len(idx)} {which} samples, error median {err.median():.2f} cm"
    if "positions" in out:
        gap = 100 * (out["positions"][:, :1] - out["positions"][:, 1:]).norm(dim=-1).max(-1).values
        p = out["choice"].softmax(-1).max(-1).values
        line += f", hypotheses apart median {gap.median():.2f} cm (max {gap.max():.2f}), choice's top probability median {p.median():.2f}"
    return line


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("cache", help="a frame cache (python -m grounding.train.cache)")
    ap.add_argument("--action", default="pour")
    ap.add_argument("--policy", action="append", default=[], help="a policy checkpoint (repeatable)")
    ap.add_argument("--all", action="store_true", help="the policies on every sample, not only held-out episodes")
    ap.add_argument("--out", help="also write the report here (Markdown)")
    args = ap.parse_args(argv)
    from policy.model import actions
    from grounding.train.cache import open_caches
    from policy.train.trainer import policy_samples
    from sim.dataset import DatasetError
    try:
        cache = open_caches(args.cache)
        samples = policy_samples(cache)
        if args.action not in actions():
            raise ValueError(f"--action: one of {', '.join(actions())}, got {args.action!r}")
        fk = first_keypoints(cache, samples, actions().index(args.action))
        lines = [f"Regenerate: `python experiments/keypoint_modes.py {' '.join(argv if argv is not None else sys.argv[1:])}`", "",
                 f"{args.action}'s first keypoint, {len(fk['index'])} samples, label - target horizontally:", "",
                 f"- world frame: {clusters(fk['world'][:, :2])}",
                 f"- the hand's heading frame: {clusters(fk['heading'][:, :2])}",
                 *(f"- {hypothesis_gaps(p, cache, samples, fk['index'], not args.all)}" for p in args.policy)]
    except (DatasetError, ValueError) as err:
        return fail(err)
    text = "\n".join(lines) + "\n"
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())
