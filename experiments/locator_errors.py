"""Where the policy's arguments are, by its own encoder and by a grounder shown the whole scene.

    python experiments/locator_errors.py policy/checkpoints/policy.safetensors \\
        --locator policy/checkpoints/locator.safetensors --data data/cache/demos-test-64-110 \\
        [--actions lift,pour] [--out FILE.md]

Over a frame cache's observations before each action's first keypoint (where the policy places it,
`policy.train.policy_samples` with step 0), each argument's horizontal localisation error (cm, against
its true pose: scoring only) by the policy's encoder, which is shown only the action's arguments, and
by the grounder, shown every object of the episode (`policy.learned`'s locator): median, 90th
percentile and the share more than 3 cm off, per action and argument slot.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import command_line, fail, publish

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def errors(net, locator, cache, actions: list[str] | None = None, batch: int = 32) -> dict[tuple[str, int], dict]:
    """(action, argument slot) -> {"policy": xy errors (m), "locator": xy errors (m)}."""
    import torch

    from grounding.train.trainer import Batches as SceneBatches
    from policy.model import actions as action_names
    from policy.train.trainer import Batches
    names = action_names()
    policy_batches = Batches.of(cache, net)
    scene_batches = SceneBatches(cache, locator.config.cameras, locator.config.converse)
    s = policy_batches.samples
    rows = np.flatnonzero((s.step == 0) & ~s.done)
    if actions is not None:
        rows = rows[np.isin(s.action[rows], [names.index(a) for a in actions])]
    poses = cache.array("poses")
    out: dict[tuple[str, int], dict] = {}
    with torch.no_grad():
        for lo in range(0, len(rows), batch):
            order, scene, *_ = policy_batches.get(rows[lo:lo + batch])
            own = net.encoder.encode(scene)["position"].numpy()
            m = s.observation[order]                       # sorted, as the grounder's batch is
            whole = locator.encode(scene_batches.get(m)[0])["position"].numpy()
            for k, row in enumerate(order):
                for slot, j in enumerate(s.slots[row]):
                    if j < 0:
                        continue
                    true = poses[m[k], j, :2, 3]
                    cell = out.setdefault((names[s.action[row]], slot), {"policy": [], "locator": []})
                    mine = own[k, j if net.config.whole_scene else slot, :2]
                    cell["policy"].append(float(np.linalg.norm(mine - true)))
                    cell["locator"].append(float(np.linalg.norm(whole[k, j, :2] - true)))
    return out


def markdown(table: dict, command: str, title: str) -> str:
    lines = [f"# {title}", "", f"Regenerate: `{command}`", "",
             "| action | argument | observations | policy encoder: median / p90 cm, > 3 cm | grounder, whole scene: median / p90 cm, > 3 cm |",
             "|---|---|---|---|---|"]
    for (action, slot), cell in sorted(table.items()):
        parts = []
        for who in ("policy", "locator"):
            e = 100 * np.asarray(cell[who])
            parts.append(f"{np.median(e):.2f} / {np.percentile(e, 90):.2f}, {np.mean(e > 3):.0%}")
        lines.append(f"| {action} | {slot + 1} | {len(cell['policy'])} | {parts[0]} | {parts[1]} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("checkpoint", help="a policy checkpoint")
    ap.add_argument("--locator", required=True, help="a grounding checkpoint with locate")
    ap.add_argument("--data", required=True, help="a frame cache (python -m grounding.train.cache)")
    ap.add_argument("--actions", help="comma-separated actions (default: every one the cache has)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", help="write the Markdown here (default: print it)")
    args = ap.parse_args(argv)
    import torch

    from grounding.train.cache import FrameCache
    from grounding.models import load_checkpoint as load_grounder
    from policy.model import actions as action_names
    from policy.model import load_checkpoint
    from sim.dataset import DatasetError
    torch.set_num_threads(args.threads)
    chosen = None if not args.actions else [a.strip() for a in args.actions.split(",") if a.strip()]
    unknown = [a for a in chosen or [] if a not in action_names()]
    if unknown:
        print(f"error: --actions: unknown {', '.join(unknown)}", file=sys.stderr)
        return 2
    try:
        net, _ = load_checkpoint(args.checkpoint)
        locator, _ = load_grounder(args.locator)
        cache = FrameCache(args.data)
        table = errors(net, locator, cache, chosen)
    except (DatasetError, OSError, ValueError) as err:
        return fail(err)
    command = command_line(__file__, argv)
    text = markdown(table, command, f"Where the policy's arguments are: its encoder or the grounder ({args.data})")
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())
