"""A policy's keypoint errors per action and per step of the action, on a frame cache's keypoint
observations (median and 90th percentile, translation cm and rotation degrees).

    python experiments/policy_steps.py policy/checkpoints/policy.safetensors --data data/cache/dagger3-train-64-275 \\
        [--actions grasp,put-on] --out out/steps.md

On a DAgger cache of the same policy (its own states, which its training never saw) this shows
whether a later keypoint corrects an early one's error or repeats it.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import command_line, fail, publish

import sys

import numpy as np


def step_errors(checkpoint: str, data: str, actions: list[str] | None = None) -> dict[tuple[str, int], np.ndarray]:
    """(action, step) -> (n, 2) translation (cm) and rotation (deg) errors of the moving keypoint samples."""
    import torch
    from grounding.train.cache import open_caches
    from policy.model import actions as names, rotation_error_deg
    from policy.train.trainer import Batches, TrainConfig, run_batches
    from policy.model import load_checkpoint
    net, _ = load_checkpoint(checkpoint)
    b = Batches.of(open_caches(data), net)
    s = b.samples
    vocab = names()
    unknown = [a for a in actions or [] if a not in vocab]
    if unknown:
        raise ValueError(f"--actions: unknown {', '.join(unknown)} (known: {', '.join(vocab)})")
    want = np.ones(len(s), bool) if not actions else np.isin(s.action, [vocab.index(a) for a in actions])
    idx = np.flatnonzero(want & s.at_keypoint & ~s.done)
    out: dict[tuple[str, int], list] = {}
    with torch.no_grad():
        for rows, o, t, _ in run_batches(net, b, idx, "cpu", TrainConfig()):
            cm = 100 * (o["position"] - t["keypoint"][:, :3]).norm(dim=-1).numpy()
            deg = rotation_error_deg(o["rotation"], t["rotation"]).numpy()
            for r, c, d in zip(rows, cm, deg):
                out.setdefault((vocab[s.action[r]], int(s.step[r])), []).append((c, d))
    return {k: np.asarray(v) for k, v in sorted(out.items())}


def markdown(errors: dict, command: str) -> str:
    lines = [f"Regenerate: `{command}`", "",
             "| action | step | n | translation median cm (p90) | rotation median deg (p90) |", "|---|---|---|---|---|"]
    for (a, k), e in errors.items():
        lines.append(f"| {a} | {k} | {len(e)} | {np.median(e[:, 0]):.2f} ({np.percentile(e[:, 0], 90):.2f}) | "
                     f"{np.median(e[:, 1]):.1f} ({np.percentile(e[:, 1], 90):.1f}) |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("checkpoint")
    ap.add_argument("--data", required=True, help="a frame cache (comma-separated: several)")
    ap.add_argument("--actions", help="comma-separated action names (default: all)")
    ap.add_argument("--out", help="write the Markdown table here (default: print it)")
    args = ap.parse_args(argv)
    from sim.dataset import DatasetError
    try:
        errors = step_errors(args.checkpoint, args.data, args.actions.split(",") if args.actions else None)
    except (DatasetError, ValueError) as err:
        return fail(err)
    text = markdown(errors, command_line(__file__, argv))
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())
