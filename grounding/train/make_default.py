"""python -m grounding.train.make_default: the one command that makes a committed grounding checkpoint
from a generated dataset: frame caches, training, calibration, evaluation, installation.

    python -m grounding.train.make_default --model ootamp --data data/demos --minutes 120 [--threads 2] [--install] \
        [--hard data/demos-hard]

1. frame caches of DATA/train and DATA/test (`grounding.data`, under data/cache/, named by the
   dataset, split, size and episode count: a grown dataset gets new caches); DATA may name several
   datasets, comma-separated (the eleven tasks' and random compositions', say): their training
   caches are read as one, and each test split is scored;
2. `grounding.train` on the training cache for `--minutes`, or fine-tuning `--init` (the card then
   adds its card's minutes and steps to the totals) (validated on 5% of each task's
   training episodes; resumed when RUNS/MODEL holds an unfinished run of the same data);
3. `grounding.evaluate` of the last checkpoint on the test split, per-predicate temperature + bias
   fitted first on the held-out training episodes -> RUNS/MODEL/eval (metrics, plots);
4. with `--hard HARD`: the calibrated checkpoint also scored on HARD/test (a harder split of
   `sim.generate`: unseen colours, more distractors, jittered cameras) -> RUNS/MODEL/eval-hard;
5. with `--install`: the calibrated checkpoint to grounding/checkpoints/MODEL.safetensors, its
   card (config, data, budget, test metrics, this command) to MODEL.json beside it, and with
   `--as-default` also to grounder.safetensors (what `--grounding learned` loads); a parts head beside a
   replaced checkpoint (`grounding.parts_head`, fitted to the old one) is removed, to be fitted anew.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail

import json
import shutil
import sys
from pathlib import Path

from grounding import CHECKPOINTS


def default_caches(data: Path | str, size: int, hard: str | None = None, progress: bool = True,
                   root: Path = Path("data/cache")) -> dict:
    """Frame caches of a dataset, or of several comma-separated ones, built where missing, under
    `root` named by dataset, split, size and episode count (a grown dataset gets new ones):
    "train" (one cache, or the comma-separated caches read as one), "test" (the first dataset's),
    "tests" (every dataset's test cache by dataset) and with `hard` "hard"."""
    from grounding.train.cache import CacheConfig, build
    from sim.dataset import DatasetError, episode_files

    def cache(where: Path) -> Path:
        n = len(episode_files(where))
        if not n:
            raise DatasetError(f"{where}: no episode files (python -m sim.generate ... --out {where.parent})")
        return build(where, Path(root) / f"{where.parent.name}-{where.name}-{size}-{n}", CacheConfig(size=size),
                     progress=progress)

    datasets = [Path(d) for d in str(data).split(",") if d]
    if not datasets:
        raise DatasetError("--data: no dataset named")
    train = [cache(d / "train") for d in datasets]
    tests = {str(d): cache(d / "test") for d in datasets}
    caches = {"train": train[0] if len(train) == 1 else ",".join(map(str, train)),
              "test": tests[str(datasets[0])], "tests": tests}
    if hard:
        caches["hard"] = cache(Path(hard) / "test")
    return caches


def init_card(init: str | None, minutes: float, steps: int) -> dict:
    """A card's training budget: `minutes` and `steps` of this run, and for a fine-tuned one where it
    started (the checkpoint, its card's command) and the totals over both (when it has a card)."""
    out = {"minutes": minutes, "steps": steps}
    if not init:
        return out
    card = Path(init).with_suffix(".json")
    prior = json.loads(card.read_text()) if card.is_file() else {}
    before_m, before_s = prior.get("minutes_total", prior.get("minutes")), prior.get("steps_total", prior.get("steps"))
    return {**out, "init": str(init), "init_command": prior.get("command"),
            "minutes_total": None if before_m is None else before_m + minutes,
            "steps_total": None if before_s is None else before_s + steps}


def shown(path: Path) -> str:
    """`path` relative to the repository when inside it (what a committed card names), else as it is."""
    try:
        return str(Path(path).resolve().relative_to(CHECKPOINTS.resolve().parents[1]))
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m grounding.train.make_default", epilog=1)
    ap.add_argument("--model", default="ootamp", choices=("ootamp", "pertamp"))
    ap.add_argument("--data", default="data/demos",
                    help="a dataset of python -m sim.generate (train/ and test/), or several comma-separated: trained on "
                         "together, each test split scored (the card's test: the first's; tests: the others')")
    ap.add_argument("--minutes", type=float, default=120.0, help="training budget")
    ap.add_argument("--size", type=int, default=64, help="camera pixels of the caches and the model")
    ap.add_argument("--runs", default="runs", help="where the run goes (RUNS/MODEL)")
    ap.add_argument("--threads", type=int, help="torch threads (default: every core)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lr", type=float, help="peak learning rate (default: the trainer's; lower it to fine-tune)")
    ap.add_argument("--object-colour", type=float, metavar="P",
                    help="probability that an object gets a colour of its own in a training batch (default: the trainer's)")
    ap.add_argument("--mix", metavar="W1,W2,...", help="with several --data: each dataset's share of a batch "
                    "(default: by size)")
    ap.add_argument("--init", metavar="CHECKPOINT",
                    help="fine-tune from this grounder (its card's minutes count towards the budget reported)")
    ap.add_argument("--hard", metavar="DATA", help="also score on DATA/test, a harder split (sim.generate --colors heldout ...)")
    ap.add_argument("--install", action="store_true", help="copy the result into grounding/checkpoints/")
    ap.add_argument("--as-default", action="store_true", help="with --install: also as grounder.safetensors")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from grounding.evaluate import metrics as evaluate
    from grounding.train.trainer import TrainConfig, parse_mix, train
    from sim.dataset import DatasetError
    try:
        caches = default_caches(args.data, args.size, args.hard, progress=not args.no_progress)
        run = Path(args.runs) / args.model
        resume = (run / "last.safetensors").is_file()
        if resume:
            from grounding.models import load_checkpoint
            _, extra = load_checkpoint(run / "last.safetensors")
            if extra.get("data") != str(caches["train"]):
                raise DatasetError(f"{run}: a run on {extra.get('data')}, not {caches['train']}; move it away first")
        overrides = {**({"lr": args.lr} if args.lr else {}),
                     **({} if args.object_colour is None else {"object_colour": args.object_colour}),
                     **({"mix": parse_mix(args.mix)} if args.mix else {})}
        result = train(args.model, str(caches["train"]), str(run), None, args.minutes,
                       TrainConfig(seed=args.seed, **overrides),
                       None if args.init else {"size": args.size}, resume=resume, progress=not args.no_progress,
                       threads=args.threads, init=args.init)
        print(json.dumps(result))
        trained = (run / "last.safetensors").stat().st_mtime

        def evaluated(out: Path, *more: str) -> int:
            """Score into `out` (grounding.evaluate), unless a finished score there is newer than the training."""
            if (out / "metrics.json").is_file() and (out / "metrics.json").stat().st_mtime >= trained:
                print(f"{out}: scored after the last training step; kept")
                return 0
            return evaluate.main([*more, "--out", str(out)])

        code = evaluated(run / "eval", str(run / "last.safetensors"), "--data", str(caches["test"]),
                         "--calibrate-held-out", str(caches["train"]))
        if code:
            return code
        if args.hard:
            code = evaluated(run / "eval-hard", str(run / "eval" / "calibrated.safetensors"), "--data", str(caches["hard"]))
            if code:
                return code
        for dataset, test in list(caches["tests"].items())[1:]:
            code = evaluated(run / f"eval-{Path(dataset).name}", str(run / "eval" / "calibrated.safetensors"),
                             "--data", str(test))
            if code:
                return code
    except (DatasetError, ValueError) as err:
        return fail(err)
    if args.install:
        metrics = json.loads((run / "eval" / "metrics.json").read_text())
        CHECKPOINTS.mkdir(exist_ok=True)
        targets = [CHECKPOINTS / f"{args.model}.safetensors"] + ([CHECKPOINTS / "grounder.safetensors"] if args.as_default else [])
        from grounding import parts_head
        for target in targets:
            shutil.copyfile(run / "eval" / "calibrated.safetensors", target)
            stale = parts_head.head_path(target)
            if stale.is_file():          # fitted to the checkpoint this one replaces: load_grounder would refuse it
                stale.unlink()
                stale.with_suffix(".json").unlink(missing_ok=True)
                print(f"removed {shown(stale)}, fitted to the replaced checkpoint; fit a new one: python -m "
                      f"grounding.train.fit_head {shown(target)} --data data/cache/demos-fit-train-64-540 --frames "
                      f"data/cache/demos-fit-train-128-540 --every 4 --epochs 24 --search 0.3")
        card = {"model": args.model, "command": "python -m grounding.train.make_default " + " ".join(argv or sys.argv[1:]),
                "train_cache": str(caches["train"]), "test_cache": str(caches["test"]),
                "seed": args.seed, **init_card(args.init, args.minutes, result["step"]),
                "test": {k: metrics[k] for k in ("macro_f1", "precision", "exact_state", "ece")},
                "test_per_predicate_f1": {p: round(v["f1"], 4) for p, v in metrics["per_predicate"].items()}}
        for dataset, test in list(caches["tests"].items())[1:]:
            more = json.loads((run / f"eval-{Path(dataset).name}" / "metrics.json").read_text())
            card.setdefault("tests", {})[dataset] = {"cache": str(test),
                                                     **{k: more[k] for k in ("macro_f1", "precision", "exact_state", "ece")}}
        if args.hard:
            hard = json.loads((run / "eval-hard" / "metrics.json").read_text())
            card["hard_cache"] = str(caches["hard"])
            card["hard"] = {k: hard[k] for k in ("macro_f1", "precision", "exact_state", "ece")}
            card["hard_per_predicate_f1"] = {p: round(v["f1"], 4) for p, v in hard["per_predicate"].items()}
        from common.checkpoints import write_card
        for target in targets:
            write_card(target, card if target == targets[0] else {"copy_of": shown(targets[0]), **card})
        print(f"installed {', '.join(str(t) for t in targets)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
