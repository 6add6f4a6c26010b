"""What a two-step fine stage sees after an action's approach: validation samples of `policy.descents`
caches, each camera's image with the expert's keypoint (green), the coarse keypoint drawn as in training
(red) and the stage's refined one (blue) projected into it.

    python experiments/descent_views.py policy/checkpoints/fine.safetensors \\
        --data data/fine/demos-train,data/fine/dagger3-train,data/fine/descents,data/fine/descents-grasp --actions grasp,put-on,push --per-action 2 \\
        --out docs/policy/descent_views.png
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def project(K: np.ndarray, X_WC: np.ndarray, p: np.ndarray) -> tuple[float, float] | None:
    """Pixel (u, v) of world point p, None behind the camera."""
    q = X_WC[:3, :3].T @ (np.asarray(p, float) - X_WC[:3, 3])
    if q[2] <= 1e-6:
        return None
    u, v, w = K @ q
    return u / w, v / w


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("checkpoint", help="a two-step fine stage (policy.fine train --steps 2)")
    ap.add_argument("--data", required=True, help="comma-separated fine caches, as the stage was trained on (its validation split)")
    ap.add_argument("--actions", default="grasp,put-on,push")
    ap.add_argument("--per-action", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="the PNG")
    args = ap.parse_args(argv)
    import dataclasses
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch
    from policy.train.fine import FineBatches, FineCache, split
    from policy.fine import load_checkpoint
    from policy.model import actions
    from sim.dataset import DatasetError
    try:
        net, _ = load_checkpoint(args.checkpoint)
        if net.config.steps < 2:
            raise ValueError(f"{args.checkpoint}: a one-step stage (it knows only first keypoints)")
        caches = [FineCache(p) for p in args.data.split(",") if p]
        batches = FineBatches(caches, dataclasses.replace(net.config, actions=tuple(actions())))
        _, val = split(batches, 0.1, 0)
        names = actions()
        wanted = [a.strip() for a in args.actions.split(",") if a.strip()]
        unknown = [a for a in wanted if a not in names]
        if unknown:
            raise ValueError(f"--actions: unknown {', '.join(unknown)}")
        rng = np.random.default_rng(args.seed)
        rows = []
        for a in wanted:
            pool = val[(batches.action[val] == names.index(a)) & (batches.step[val] == 1)]
            rows += [(a, int(i)) for i in pool[:args.per_action]]
        if not rows:
            raise ValueError(f"{args.data}: no validation samples of {', '.join(wanted)} after the approach")
    except (DatasetError, ValueError) as err:
        return fail(err)
    cams = net.config.cameras
    fig, axes = plt.subplots(len(rows), len(cams), figsize=(2.6 * len(cams), 2.6 * len(rows)), squeeze=False)
    net.eval()
    for r, (a, i) in enumerate(rows):
        inputs, t = batches.get(np.array([i]), rng)
        with torch.no_grad():
            o = net(**inputs)
        p = t["p"][0].double().numpy()
        truth, refined = p + t["delta"][0].double().numpy(), p + o["delta"][0].double().numpy()
        ci, row = batches.where[i]
        arr = caches[ci].arrays
        for c, name in enumerate(cams):
            k = caches[ci].cameras.index(name)
            ax = axes[r, c]
            ax.imshow(arr["rgb"][row, k])
            K, X = np.asarray(arr["K"][row, k], float), np.asarray(arr["X_WC"][row, k], float)
            for point, colour, label in ((p, "red", "coarse"), (truth, "lime", "expert"), (refined, "deepskyblue", "refined")):
                uv = project(K, X, point)
                if uv is not None:
                    ax.plot(*uv, "x" if label != "expert" else "o", color=colour, ms=7, mew=2, mfc="none", label=label)
            ax.set_xlim(0, arr["rgb"].shape[3] - 1)
            ax.set_ylim(arr["rgb"].shape[2] - 1, 0)
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                err = 100 * np.linalg.norm(refined - truth)
                ax.set_ylabel(f"{a}\n{100 * np.linalg.norm(p - truth):.1f} -> {err:.1f} cm", fontsize=8)
            if r == 0:
                ax.set_title(name, fontsize=9)
    axes[0, 0].legend(fontsize=6, loc="lower left")
    fig.suptitle("After the approach: expert (green), coarse (red), refined (blue)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(out)
    print(f"wrote {out} ({len(rows)} samples)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
