"""The policy ablation: the thesis's baseline and each addition beyond it, one training budget for
every row, scored on held-out training episodes and in closed loop.

    python benchmarks/policy_ablation.py --data data/demos --minutes 30 --trials 5 --out runs/policy-ablation \\
        [--rows all|NAME,...] [--dagger data/dagger] [--threads 1] [--workers 1] [--report docs/policy/ablation.md]

Rows (each trained for `--minutes` on DATA/train's frame cache (`grounding.make_default`'s, under
data/cache/), the encoder started from `--init-encoder` (default the committed OOTAMP grounder),
validated on 5% of each task's episodes, then `--trials` closed-loop trials per action with
`policy.evaluate`'s seeds):

    default        anchored translation (softmax over the arguments, the hand and a heat-map point +
                   a bounded offset), the heat map supervised (RVT-2's), step input, actions balanced,
                   augmented batches
    no_heat        the heat map learned only through the translation loss (no heat supervision)
    anchor         the anchor choice supervised: cross-entropy to the anchor nearest the keypoint
    regress        translation regressed by an MLP (the thesis's head)
    no_step        without the step (progress) input
    natural        keypoint samples as frequent as the data has them (no action balance)
    no_augment     no colour / camera-turn augmentation
    thesis         regress + natural + no augmentation + no step input: the thesis's recipe on our encoder
    pertamp        the PerTAMP encoder, started from the committed PerTAMP grounder
    dagger         the default on the demonstrations + `--dagger` episodes (`policy.dagger`)

Every row is resumable (a finished one is read back; training and trials resume); OUT/<row>/row.json
holds its scores; the report is a Markdown table (closed-loop mean and worst action, validation
translation / rotation error).
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import command_line, fail, publish

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@dataclass(frozen=True)
class Row:
    name: str
    config: dict = field(default_factory=dict)      # PolicyConfig overrides
    train: dict = field(default_factory=dict)       # TrainConfig overrides
    encoder: bool = True                            # start the encoder from --init-encoder
    grounder: str | None = None                     # ... or from this grounding checkpoint
    dagger: bool = False
    what: str = ""


ROWS = (
    Row("default", what="anchored translation, supervised heat map, step input, balanced actions, augmentation"),
    Row("no_heat", train={"heat_weight": 0.0}, what="heat map unsupervised"),
    Row("anchor", train={"anchor_weight": 0.1}, what="anchor choice supervised (nearest anchor)"),
    Row("regress", config={"translation": "regress"}, what="regressed translation (the thesis's head)"),
    Row("no_step", config={"step_input": False}, what="no step (progress) input"),
    Row("natural", train={"balance_actions": False}, what="natural action frequencies"),
    Row("no_augment", train={"augment": False}, what="no augmentation"),
    Row("thesis", config={"translation": "regress", "step_input": False},
        train={"balance_actions": False, "augment": False}, what="the thesis's recipe on our encoder"),
    Row("pertamp", grounder="grounding/checkpoints/pertamp.safetensors",
        what="PerTAMP encoder, started from the committed PerTAMP grounder"),
    Row("dagger", dagger=True, what="the default + DAgger episodes"),
)


def run_row(row: Row, args, base: dict) -> dict:
    import numpy as np
    from grounding.train.cache import open_caches
    from grounding.train.trainer import episode_observations, held_out_episodes
    from policy.evaluate.cli import main as evaluate_policy
    from policy.train.make_default import dagger_cache
    from policy.model import PolicyConfig
    from policy.train.trainer import Batches, TrainConfig, metrics, train
    from policy.model import load_checkpoint
    from common.files import atomic_write_text
    out = Path(args.out) / row.name
    done = out / "row.json"
    if done.is_file():
        return json.loads(done.read_text())
    data = base["train"]
    if row.dagger:
        if not args.dagger:
            raise ValueError(f"row {row.name}: needs --dagger DIR (policy.dagger episodes)")
        data = ",".join([data] + [str(dagger_cache(Path(d), args.size, True, Path(args.caches))) for d in args.dagger])
    config = {**base["config"], **row.config}
    train_cfg = TrainConfig(seed=args.seed, **row.train)
    init = args.init_encoder if row.encoder and args.init_encoder != "none" else None
    if row.grounder:
        init = str(Path(__file__).resolve().parents[1] / row.grounder)
    resume = (out / "last.safetensors").is_file()
    train(data, str(out), args.minutes, train_cfg, PolicyConfig(**config), resume=resume,
          threads=args.threads, init_encoder=None if resume else init)
    best = out / ("best.safetensors" if (out / "best.safetensors").is_file() else "last.safetensors")
    net, info = load_checkpoint(best)
    cache = open_caches(data)
    held = held_out_episodes(getattr(cache, "parts", [cache])[0], train_cfg.val_fraction, train_cfg.seed)
    batches = Batches.of(cache, net)
    s = batches.samples
    val = np.flatnonzero(np.isin(s.observation, episode_observations(cache, held)) & s.at_keypoint)
    m = metrics(net, batches, val, "cpu", train_cfg) if len(val) else {}
    result = {"row": row.name, "what": row.what, "val": m, "steps": info["state"]["step"], "success": None}
    if args.trials:
        code = evaluate_policy([str(best), "--actions", args.actions, "--trials", str(args.trials),
                              "--out", str(out / "eval"), "--workers", str(args.workers), "--no-record", "--no-progress"])
        if code:
            raise ValueError(f"row {row.name}: policy.evaluate failed ({code})")
        r = json.loads((out / "eval" / "results.json").read_text())
        result.update(success=r["success"], mean_success=r["mean_success"])
    atomic_write_text(done, json.dumps(result, indent=1, default=float))
    return result


def report(results: dict[str, dict], args, command: str) -> str:
    lines = [f"# Policy ablation ({args.minutes:g} min of training a row, {args.trials} closed-loop trials per action, "
             f"this machine's CPU)", "", f"Regenerate: `{command}`", "",
             "| row | what | closed-loop mean | worst action | val translation (cm) | val rotation (deg) | steps |",
             "|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        if r.get("success"):
            worst = min(r["success"].items(), key=lambda kv: kv[1])
            mean, worst = f"{r['mean_success']:.1%}", f"{worst[0]} {worst[1]:.0%}"
        else:
            mean = worst = "-"
        v = r.get("val") or {}
        tr = f"{100 * v['translation_m']:.1f}" if "translation_m" in v else "-"
        rot = f"{v['rotation_deg']:.1f}" if "rotation_deg" in v else "-"
        lines.append(f"| {name} | {r['what']} | {mean} | {worst} | {tr} | {rot} | {r['steps']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from policy.train.make_default import GROUNDER
    ap = command_parser(__doc__, epilog=1)
    ap.add_argument("--data", required=True, help="a dataset of python -m sim.generate (with train/ and test/)")
    ap.add_argument("--out", required=True, help="runs (resumed)")
    ap.add_argument("--minutes", type=float, default=30.0, help="training budget of every row")
    ap.add_argument("--trials", type=int, default=5, help="closed-loop trials per action (0: none)")
    ap.add_argument("--actions", default="all", help="the actions the trials cover (policy.evaluate --actions)")
    ap.add_argument("--rows", default="all", help="all, or comma-separated row names")
    ap.add_argument("--dagger", action="append", default=[], metavar="DIR", help="policy.dagger episodes (the dagger row)")
    ap.add_argument("--init-encoder", default=str(GROUNDER), help="grounding checkpoint the encoder starts from ('none')")
    ap.add_argument("--config", default="{}", help="policy config overrides of every row, as JSON")
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--caches", default="data/cache", help="where the frame caches are built and found")
    ap.add_argument("--threads", type=int, help="torch threads (1 where other jobs share the cores)")
    ap.add_argument("--workers", type=int, default=1, help="closed-loop evaluation processes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", help="also write the Markdown table here")
    args = ap.parse_args(argv)
    names = [r.name for r in ROWS]
    chosen = names if args.rows == "all" else [n.strip() for n in args.rows.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        print(f"error: unknown row {', '.join(unknown)}; rows: {', '.join(names)}", file=sys.stderr)
        return 2
    from grounding.train.make_default import default_caches
    from sim.dataset import DatasetError
    results = {}
    try:
        overrides = json.loads(args.config)
        caches = default_caches(Path(args.data), args.size, root=Path(args.caches))
        base = {"train": str(caches["train"]), "config": overrides}
        for name in chosen:
            results[name] = run_row(next(r for r in ROWS if r.name == name), args, base)
            print(f"{name}: closed-loop mean {results[name].get('mean_success')}", flush=True)
    except (DatasetError, ValueError) as err:
        return fail(err)
    command = command_line(__file__, argv)
    text = report(results, args, command)
    out = Path(args.out)
    return publish(text, out / "ablation.md", args.report)


if __name__ == "__main__":
    sys.exit(main())
