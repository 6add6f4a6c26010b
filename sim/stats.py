"""python -m sim.stats DIR: what a generated dataset holds.

Writes ``DIR/stats/stats.md`` and ``stats.json`` (episodes and observations per split and task,
observations per action, base rate of every predicate: the share of its candidate atoms that are
true over all observations) and ``example_<task>.png`` (one episode's first keypoint-arrival
frame: every camera's RGB, depth and instance mask, and the canonical views).
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail


import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from sim.dataset import DatasetError, EpisodeFile, episode_files


def dataset_stats(root: str | Path) -> dict:
    root = Path(root)
    files = episode_files(root)
    if not files:
        raise DatasetError(f"{root}: no episode files")
    episodes, steps = Counter(), Counter()
    per_action, keypoints = Counter(), Counter()
    true, total = Counter(), Counter()
    size = 0
    for path in files:
        split = path.relative_to(root).parts[0] if len(path.relative_to(root).parts) > 2 else "all"
        with EpisodeFile(path) as ep:
            key = f"{split}/{ep.task}"
            episodes[key] += 1
            steps[key] += len(ep)
            for t in range(len(ep)):
                per_action[ep.plan[ep.action_index[t]].name] += 1
            keypoints[key] += int(ep.is_keypoint.sum())
            states = ep.states()
            preds = np.array([a.predicate for a in ep.atoms])
            for p in np.unique(preds):
                cols = states[:, preds == p]
                true[p] += int(cols.sum())
                total[p] += int(cols.size)
        size += path.stat().st_size
    return {
        "files": len(files), "bytes": size,
        "episodes": dict(sorted(episodes.items())), "observations": dict(sorted(steps.items())),
        "keypoint_observations": dict(sorted(keypoints.items())),
        "observations_per_action": dict(sorted(per_action.items())),
        "base_rate": {p: {"true": true[p], "total": total[p], "rate": round(true[p] / total[p], 5)}
                      for p in sorted(total)},
    }


def to_markdown(s: dict) -> str:
    lines = [f"# Dataset statistics\n\n{s['files']} episode files, {s['bytes'] / 1e6:.1f} MB.\n",
             "| split/task | episodes | observations | keypoint observations |", "|---|---|---|---|"]
    for k in s["episodes"]:
        lines.append(f"| {k} | {s['episodes'][k]} | {s['observations'][k]} | {s['keypoint_observations'][k]} |")
    lines += ["", "| action | observations |", "|---|---|"]
    lines += [f"| {a} | {n} |" for a, n in s["observations_per_action"].items()]
    lines += ["", "| predicate | true | candidates | base rate |", "|---|---|---|---|"]
    lines += [f"| {p} | {v['true']} | {v['total']} | {v['rate']:.4f} |" for p, v in s["base_rate"].items()]
    return "\n".join(lines) + "\n"


def example_frames(root: Path, out: Path, per_task: int = 1) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seen = defaultdict(int)
    written = []
    for path in episode_files(root):
        with EpisodeFile(path) as ep:
            if seen[ep.task] >= per_task:
                continue
            seen[ep.task] += 1
            t = int(np.flatnonzero(ep.is_keypoint)[min(1, int(ep.is_keypoint.sum()) - 1)])
            obs = ep.observation(t)
            cams = list(obs.cameras.values())
            n = max(len(cams), len(ep.references))
            fig, axes = plt.subplots(4, n, figsize=(2.2 * n, 9), squeeze=False)
            for ax in axes.flat:
                ax.axis("off")
            for j, c in enumerate(cams):
                axes[0, j].imshow(c.rgb)
                axes[0, j].set_title(c.name, fontsize=8)
                axes[1, j].imshow(c.depth, cmap="viridis")
                axes[2, j].imshow(c.mask, cmap="tab20", interpolation="nearest")
            for j, (name, img) in enumerate(ep.references.items()):
                axes[3, j].imshow(img)
                axes[3, j].set_title(name, fontsize=8)
            fig.suptitle(f"{ep.task} seed {ep.seed} step {t}: {ep.action(t)}", fontsize=9)
            target = out / f"example_{ep.task}.png"
            fig.savefig(target, dpi=80)
            plt.close(fig)
            written.append(target)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m sim.stats")
    ap.add_argument("root", help="dataset directory (as written by python -m sim.generate)")
    ap.add_argument("--out", help="output directory (default ROOT/stats)")
    args = ap.parse_args(argv)
    root = Path(args.root)
    out = Path(args.out) if args.out else root / "stats"
    try:
        s = dataset_stats(root)
    except DatasetError as err:
        return fail(err)
    out.mkdir(parents=True, exist_ok=True)
    from common.files import atomic_write_text
    atomic_write_text(out / "stats.json", json.dumps(s, indent=1))
    atomic_write_text(out / "stats.md", to_markdown(s))
    pngs = example_frames(root, out)
    print(to_markdown(s))
    print(f"wrote {out / 'stats.md'}, {out / 'stats.json'} and {len(pngs)} example PNG(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
