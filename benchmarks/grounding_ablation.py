"""The grounding ablation: OOTAMP vs PerTAMP and each addition beyond the thesis, one training
budget for every row, scored on the test split.

    python benchmarks/grounding_ablation.py --data data/demos --minutes 20 --out runs/ablation \\
        [--steps N] [--hard data/demos-hard] [--rows all|NAME,...] [--threads 1] [--report docs/grounding/ablation.md]

Rows (each trained from scratch for `--minutes`, or with `--steps` for N steps (the fairer budget
where other jobs share the cores; `--minutes` then only caps it, uncapped by default), on DATA/train less 5% of each task's episodes,
validated on those, scored on all of DATA/test and with `--hard` on HARD/test; the frame caches
are `grounding.make_default`'s, under `--caches` (data/cache/), built where missing):

    ootamp        the default: depth, 4 cameras, location + mask supervision, converse, balanced, 64 px
    pertamp       PerTAMP with the same switches
    no_depth      RGB only (positions regressed from the object tokens, no mask supervision)
    no_location   no location or mask supervision (the soft segmentation learns from the atoms alone)
    no_mask       location supervision without mask supervision
    front_only    the front camera alone
    natural       natural class frequencies instead of balanced ones
    no_augment    no colour or camera-turn augmentation (grounding.augment)
    object_colour besides, each object its own colour half the time (AugmentConfig.object_colour)
    size_32       32 px cameras
    no_converse   right and behind decoded as predicates of their own, not as the transposed
                  left and front rows (OOTAMPConfig.converse / PerTAMPConfig.converse off)
    calibrated    the default row's checkpoint with per-predicate temperatures and biases fitted
                  on its held-out validation episodes (no training of its own)

Every row is resumable (a finished one is skipped, an interrupted one resumes from its last
checkpoint); OUT/<row>/metrics.json holds its scores; the report is a Markdown table.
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
    model: str = "ootamp"
    config: dict = field(default_factory=dict)
    train: dict = field(default_factory=dict)
    what: str = ""


ROWS = (
    Row("ootamp", what="default: depth, 4 cameras, location + mask supervision, converse, balanced, 64 px"),
    Row("pertamp", "pertamp", what="PerTAMP, the same switches"),
    Row("no_depth", config={"depth": False}, what="RGB only"),
    Row("no_location", train={"locate_weight": 0.0, "mask_weight": 0.0}, what="no location or mask supervision"),
    Row("no_mask", train={"mask_weight": 0.0}, what="location supervision, no mask supervision"),
    Row("front_only", config={"cameras": ["front"]}, what="one camera (front)"),
    Row("natural", train={"balance": False}, what="natural class frequencies"),
    Row("size_32", config={"size": 32}, what="32 px cameras"),
    Row("no_converse", config={"converse": False}, what="right/behind decoded on their own, not as transposed left/front"),
    Row("no_augment", train={"augment": False}, what="no colour / camera-turn augmentation"),
    Row("object_colour", train={"object_colour": 0.5}, what="each object its own colour half the time"),
)
CALIBRATED = "calibrated"


@dataclass(frozen=True)
class Data:
    """What every row trains and scores on: a dataset, an optional harder split, where caches go."""
    path: Path
    hard: str | None = None
    caches: Path = Path("data/cache")

    def split(self, size: int) -> dict[str, Path]:
        from grounding.train.make_default import default_caches
        return default_caches(self.path, size, self.hard, root=self.caches)


def scores(model, split: dict[str, Path]) -> dict:
    """The test split's metrics, with the harder split's macro-F1 as `hard_macro_f1` when there is one."""
    from grounding.train.cache import FrameCache
    from grounding.evaluate.metrics import metrics, score
    m = metrics(score(model, FrameCache(split["test"])))
    if "hard" in split:
        m["hard_macro_f1"] = metrics(score(model, FrameCache(split["hard"])))["macro_f1"]
    return m


def run_row(row: Row, data: Data, out: Path, minutes: float, threads: int | None, seed: int,
            steps: int | None = None) -> dict:
    from grounding.train.trainer import TrainConfig, train
    from grounding.models import load_checkpoint
    done = out / row.name / "metrics.json"
    if done.is_file():
        return json.loads(done.read_text())
    split = data.split(row.config.get("size", 64))
    train(row.model, str(split["train"]), str(out / row.name), None, minutes,
          TrainConfig(seed=seed, **row.train), row.config, resume=(out / row.name / "last.safetensors").is_file(),
          max_steps=steps, threads=threads)
    model, extra = load_checkpoint(out / row.name / "last.safetensors")
    m = scores(model, split)
    m.update(parameters=sum(p.numel() for p in model.parameters()), steps=extra["state"]["step"],
             seconds=extra["state"]["seconds"])
    from common.files import atomic_write_text
    atomic_write_text(done, json.dumps(m, indent=1, default=float))
    return m


def run_calibrated(data: Data, out: Path) -> dict:
    """The default row's checkpoint, temperatures fitted on the training episodes it held out for
    validation, scored on the whole test split."""
    from grounding.train.cache import FrameCache
    from grounding.evaluate.metrics import calibrate, held_out_scores
    from grounding.models import load_checkpoint
    done = out / CALIBRATED / "metrics.json"
    if done.is_file():
        return json.loads(done.read_text())
    split = data.split(64)
    model, extra = load_checkpoint(out / "ootamp" / "last.safetensors")
    s, held = held_out_scores(model, extra, FrameCache(split["train"]))
    if held:
        calibrate(model, s)
    m = scores(model, split)
    m.update(parameters=sum(p.numel() for p in model.parameters()), steps=extra["state"]["step"],
             seconds=extra["state"]["seconds"], calibrated_on=held)
    from common.files import atomic_write_text
    atomic_write_text(done, json.dumps(m, indent=1, default=float))
    return m


def report(results: dict[str, dict], minutes: float, command: str, steps: int | None = None) -> str:
    what = {r.name: r.what for r in ROWS} | {CALIBRATED: "the default, per-predicate temperature + bias fitted on its held-out training episodes"}
    budget = f"{steps:,} training steps a row" if steps else f"{minutes:g} min of training a row"
    lines = [f"# Grounding ablation ({budget}, this machine's CPU)", "",
             "Each row trains from scratch (seed 0) on the training episodes less 5% held out, and is scored by the model "
             "alone (no refinement, parts head or consistency rules; uncalibrated but the calibrated row) on the whole test "
             "split and the harder split. Minutes are wall time: they depend on what shared the cores.", "",
             f"Regenerate: `{command}`", "",
             "| row | what | macro-F1 | worst predicate F1 | precision | exact state | ECE | harder split macro-F1 | parameters | steps | minutes |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, m in results.items():
        worst = min(m["per_predicate"].items(), key=lambda kv: kv[1]["f1"])
        hard = f"{m['hard_macro_f1']:.3f}" if "hard_macro_f1" in m else "-"
        lines.append(f"| {name} | {what.get(name, '')} | {m['macro_f1']:.3f} | {worst[0]} {worst[1]['f1']:.2f} | "
                     f"{m['precision']:.3f} | {m['exact_state']:.3f} | {m['ece']:.3f} | {hard} | {m['parameters']:,} | {m['steps']} | {m['seconds'] / 60:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, epilog=1)
    ap.add_argument("--data", required=True, help="a dataset of python -m sim.generate (with train/ and test/)")
    ap.add_argument("--out", required=True, help="runs and caches (resumed)")
    ap.add_argument("--minutes", type=float,
                    help="training budget of every row (default 20; with --steps: a cap, default none)")
    ap.add_argument("--steps", type=int, help="train every row for this many steps (batches) instead")
    ap.add_argument("--caches", default="data/cache", help="where the frame caches are built and found")
    ap.add_argument("--hard", metavar="DATA", help="also score every row on DATA/test (a harder split)")
    ap.add_argument("--rows", default="all", help="all, or comma-separated row names")
    ap.add_argument("--threads", type=int, help="torch threads (1 where other jobs share the cores)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", help="also write the Markdown table here")
    args = ap.parse_args(argv)
    if args.minutes is None:
        args.minutes = float("inf") if args.steps else 20.0
    names = [r.name for r in ROWS] + [CALIBRATED]
    chosen = names if args.rows == "all" else [n.strip() for n in args.rows.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        print(f"error: unknown row {', '.join(unknown)}; rows: {', '.join(names)}", file=sys.stderr)
        return 2
    from sim.dataset import DatasetError
    data, out = Data(Path(args.data), args.hard, Path(args.caches)), Path(args.out)
    results = {}
    try:
        for name in chosen:
            if name == CALIBRATED:
                results[name] = run_calibrated(data, out)
            else:
                row = next(r for r in ROWS if r.name == name)
                results[name] = run_row(row, data, out, args.minutes, args.threads, args.seed, args.steps)
            print(f"{name}: macro-F1 {results[name]['macro_f1']:.3f}", flush=True)
    except (DatasetError, ValueError) as err:
        return fail(err)
    command = command_line(__file__, argv)
    text = report(results, args.minutes, command, args.steps)
    return publish(text, out / "ablation.md", args.report)


if __name__ == "__main__":
    sys.exit(main())
