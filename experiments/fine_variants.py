"""Fine stages side by side, offline: first-keypoint errors per action on the validation episodes of
fine caches (each task's held-out share, as `policy.fine train` holds them out), the coarse keypoint
drawn around the true one as in training (the same draws for every stage).

    python experiments/fine_variants.py --data data/fine/demos-train-1100,data/fine/dagger3-train \\
        --stage 'data=runs/fine1100/best.safetensors' --stage 'data, 2 passes=runs/fine1100/best.safetensors:2' \\
        [--out out/fine_variants.md]

A STAGE is LABEL=CHECKPOINT[:PASSES]. Every action a stage's cache holds is refined (whatever the
checkpoint's `actions`), so the table says what the stage could do for each. A checkpoint trained on
other episodes than these caches' training share may have seen some validation episodes: compare
stages trained on the same caches.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import command_line, fail, publish

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def errors(checkpoint: str, data: str, passes: int = 1, val_fraction: float = 0.1, seed: int = 0) -> dict[str, np.ndarray]:
    """action (with " (after the approach)" for step-1 samples) -> (n, 2) refined translation (cm) and
    rotation (deg) errors on the validation episodes;
    "coarse" -> the drawn coarse keypoints' errors (n, 2)."""
    import dataclasses
    import torch
    from policy.train.fine import FineBatches, FineCache, predict, split
    from policy.fine import load_checkpoint
    from policy.model import actions
    torch.set_num_threads(1)
    net, _ = load_checkpoint(checkpoint)
    net.config = dataclasses.replace(net.config, actions=tuple(actions()))
    # samples after the approach (policy.descents) given to a one-step stage: as if first keypoints
    batches = FineBatches([FineCache(p) for p in data.split(",") if p], dataclasses.replace(net.config, steps=2))
    _, val = split(batches, val_fraction, seed)
    if not len(val):
        raise ValueError(f"{data}: no validation episodes")
    f_cm, f_deg, c_cm, c_deg = predict(net, batches, val, np.random.default_rng(seed), passes=passes)
    names = actions()
    kinds = sorted(set(zip(batches.action[val].tolist(), batches.step[val].tolist())))
    both = np.column_stack([f_cm, f_deg])
    out = {names[a] + (" (after the approach)" if s else ""): both[(batches.action[val] == a) & (batches.step[val] == s)]
           for a, s in kinds}
    out["all"] = np.column_stack([f_cm, f_deg])
    out["coarse"] = np.column_stack([c_cm, c_deg])
    return out


def markdown(results: dict[str, dict[str, np.ndarray]], command: str) -> str:
    labels = list(results)
    first = results[labels[0]]
    coarse = first["coarse"]
    lines = ["# Fine stages offline: first-keypoint errors on validation episodes", "",
             f"Regenerate: `{command}`", "",
             f"Coarse keypoints drawn as in training: median {np.median(coarse[:, 0]):.2f} cm, "
             f"{np.median(coarse[:, 1]):.1f} deg. Cells: median cm (90th percentile), median deg.", "",
             "| action | n | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    for a in [k for k in first if k != "coarse"]:
        cells = [f"{np.median(r[a][:, 0]):.2f} ({np.percentile(r[a][:, 0], 90):.2f}), {np.median(r[a][:, 1]):.1f}"
                 for r in results.values()]
        lines.append(f"| {a} | {len(first[a])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, epilog=1)
    ap.add_argument("--data", required=True, help="comma-separated fine caches (python -m policy.train.fine build)")
    ap.add_argument("--stage", action="append", required=True, metavar="LABEL=CHECKPOINT[:PASSES]")
    ap.add_argument("--out", help="write the Markdown here (default: print it)")
    args = ap.parse_args(argv)
    from sim.dataset import DatasetError
    try:
        results = {}
        for item in args.stage:
            label, sep, spec = item.partition("=")
            if not sep or not label or not spec:
                raise ValueError(f"--stage {item!r}: LABEL=CHECKPOINT[:PASSES]")
            path, _, passes = spec.partition(":")
            if passes and not (passes.isdigit() and int(passes) >= 1):
                raise ValueError(f"--stage {item!r}: PASSES a whole number >= 1")
            results[label] = errors(path, args.data, int(passes or 1))
    except (ValueError, DatasetError) as err:
        return fail(err)
    text = markdown(results, command_line(__file__, argv))
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())
