"""python -m policy.train.make_default: the one command that makes the committed policy checkpoint from a
generated dataset: frame caches, training, dataset losses, closed-loop evaluation, installation.

    python -m policy.train.make_default --data data/demos --minutes 180 [--threads 2] [--trials 20] [--install] \
        [--init policy/checkpoints/policy.safetensors --dagger data/dagger]

1. frame caches of DATA/train and DATA/test (shared with `grounding.make_default`: the same
   data/cache/ names, built only where missing); DATA may name several datasets, comma-separated
   (the eleven tasks' and random compositions', say), trained on together;
2. `policy.train` on the training cache for `--minutes`, the encoder started from
   `--init-encoder` (default: the committed OOTAMP grounder), or the whole policy fine-tuned from
   `--init` (the card then adds its card's minutes and steps to the totals), on the demonstrations
   and any `--dagger` episodes (`policy.dagger`), validated on 5% of each task's
   training episodes; resumed when RUNS/policy holds an unfinished run of the same data;
3. the best checkpoint (lowest validation loss at keypoints) scored on the test cache (the
   thesis's table 5.7 losses) and in closed loop (`policy.evaluate --range test`, `--trials` per
   action) -> RUNS/policy/eval;
4. its card (config, data, budget, success per action, this command) beside it (RUNS/policy/best.json,
   what a later `--init RUNS/policy/best.safetensors` sums its budget from); with `--install`, both
   to policy/checkpoints/policy.{safetensors,json} (what `--policy learned` loads).
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail

import json
import shlex
import shutil
import sys
from pathlib import Path

from grounding import CHECKPOINTS as GROUNDING_CHECKPOINTS
from policy import CHECKPOINTS

GROUNDER = GROUNDING_CHECKPOINTS / "ootamp.safetensors"     # the encoder a policy starts from


def dagger_cache(root: Path, size: int, progress: bool, caches: Path = Path("data/cache")) -> Path:
    """The frame cache of policy.dagger's episodes under ROOT/train (under `caches`, named as the others)."""
    from grounding.train.cache import CacheConfig, build
    from sim.dataset import episode_files
    n = len(episode_files(root / "train"))
    return build(root / "train", caches / f"{root.name}-train-{size}-{n}", CacheConfig(size=size), progress=progress)


def relative(path: str) -> str:
    """`path` relative to the repository when it lies inside it (a card must not name this machine's paths)."""
    p = Path(path).resolve()
    from common.report import ROOT
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else path


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m policy.train.make_default", epilog=1)
    ap.add_argument("--data", default="data/demos",
                    help="a dataset of python -m sim.generate (train/ and test/), or several comma-separated: trained on "
                         "together, each test split's losses reported (the card's dataset_losses: the first's)")
    ap.add_argument("--minutes", type=float, default=180.0, help="training budget")
    ap.add_argument("--size", type=int, default=64, help="camera pixels of the caches and the encoder")
    ap.add_argument("--init-encoder", default=str(GROUNDER), metavar="GROUNDING_CHECKPOINT",
                    help="start the encoder from this grounder ('none': from scratch)")
    ap.add_argument("--init", metavar="POLICY_CHECKPOINT",
                    help="fine-tune this policy instead (its card's minutes count towards the budget reported)")
    ap.add_argument("--dagger", metavar="DIR", action="append", default=[],
                    help="also train on these policy.dagger episodes (DIR/train; repeatable)")
    ap.add_argument("--config", default="{}", help="policy config overrides as JSON")
    ap.add_argument("--trials", type=int, default=20, help="closed-loop trials per action (0: skip)")
    ap.add_argument("--workers", type=int, default=1, help="closed-loop evaluation processes")
    ap.add_argument("--runs", default="runs", help="where the run goes (RUNS/policy)")
    ap.add_argument("--threads", type=int, help="torch threads (default: every core)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lr", type=float, help="peak learning rate (default: the trainer's; lower it to fine-tune)")
    ap.add_argument("--anchor-weight", type=float, help="weight of the anchor-choice cross-entropy "
                    "(policy.train.anchor_loss; default: the trainer's)")
    ap.add_argument("--precise-anchors", default="", metavar="A,B",
                    help="actions trained on their arguments' true positions plus 3 mm of noise as anchors, as precise "
                         "as their refined located positions at inference (TrainConfig.precise_anchors; default: none)")
    ap.add_argument("--install", action="store_true", help="copy the result into policy/checkpoints/")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from grounding.train.make_default import default_caches, init_card
    from policy.evaluate.cli import main as evaluate_policy
    from policy.model import HEAD_EXTENSIONS, load_checkpoint
    from policy.train.trainer import TrainConfig, dataset_losses, train
    from policy.model import PolicyConfig
    from sim.dataset import DatasetError
    from common.files import atomic_write_text
    run = Path(args.runs) / "policy"
    try:
        caches = default_caches(args.data, args.size, progress=not args.no_progress)
        data = ",".join([str(caches["train"])] + [str(dagger_cache(Path(d), args.size, not args.no_progress))
                                                  for d in args.dagger])
        resume = (run / "last.safetensors").is_file()
        if resume:
            _, info = load_checkpoint(run / "last.safetensors")
            if info.get("data") != data:
                raise DatasetError(f"{run}: a run on {info.get('data')}, not {data}; move it away first")
        encoder = None if args.init_encoder == "none" or args.init else args.init_encoder
        overrides = json.loads(args.config)
        if args.init and set(overrides) - set(HEAD_EXTENSIONS):
            raise ValueError("--init takes its checkpoint's policy config: give no --config (but "
                             f"{' or '.join(HEAD_EXTENSIONS)}, to extend its head) with it")
        result = train(data, str(run), args.minutes, TrainConfig(seed=args.seed, **({"lr": args.lr} if args.lr else {}),
                                                               **({} if args.anchor_weight is None else
                                                                  {"anchor_weight": args.anchor_weight}),
                                                               precise_anchors=tuple(a for a in args.precise_anchors.split(",") if a)),
                       PolicyConfig(**overrides), resume=resume, progress=not args.no_progress,
                       threads=args.threads, init_encoder=None if resume else encoder, init=args.init)
        print(json.dumps(result))
        best = run / ("best.safetensors" if (run / "best.safetensors").is_file() else "last.safetensors")
        net, _ = load_checkpoint(best)
        losses = dataset_losses(net, caches["test"])
        more = {dataset: {"cache": str(test), **dataset_losses(net, test)}
                for dataset, test in list(caches["tests"].items())[1:]}
        (run / "eval").mkdir(parents=True, exist_ok=True)
        atomic_write_text(run / "eval" / "dataset_losses.json", json.dumps(losses, indent=1, default=float))
        success = None
        if args.trials:
            code = evaluate_policy([str(best), "--actions", "all", "--trials", str(args.trials), "--out",
                                  str(run / "eval"), "--workers", str(args.workers), "--range", "test"]
                                 + (["--no-progress"] if args.no_progress else []))
            if code:
                return code
            success = json.loads((run / "eval" / "results.json").read_text())
    except (DatasetError, ValueError) as err:
        return fail(err)
    card = {"command": "python -m policy.train.make_default " + shlex.join(argv if argv is not None else sys.argv[1:]),
            "checkpoint": best.name, "train_cache": data, "test_cache": str(caches["test"]),
            "seed": args.seed, **init_card(args.init, args.minutes, result["step"]),
            "init_encoder": None if args.init else relative(args.init_encoder), "dataset_losses": losses,
            **({"dataset_losses_more": more} if more else {}),
            "closed_loop": None if success is None else {"trials_per_action": args.trials,
                                                          "success": success["success"],
                                                          "mean_success": success["mean_success"]}}
    from common.checkpoints import write_card
    write_card(best, card)
    if args.install:
        CHECKPOINTS.mkdir(exist_ok=True)
        shutil.copyfile(best, CHECKPOINTS / "policy.safetensors")
        write_card(CHECKPOINTS / "policy.safetensors", card)
        print(f"installed {CHECKPOINTS / 'policy.safetensors'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
