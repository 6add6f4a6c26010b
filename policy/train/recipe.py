"""python -m policy.train.recipe: the committed policy's whole training recipe as one resumable command: a
first stage from the grounder's encoder on the demonstrations, then rounds of DAgger (the latest
stage's policy acts, the expert labels what it should have done) each followed by a stage that
fine-tunes on the demonstrations plus every round so far.

    python -m policy.train.recipe --data data/demos --runs runs/recipe [--minutes 60,36,40] \
        [--dagger-episodes 30] [--threads 2] [--workers 2] [--extend JSON] [--install]

Stage k is `python -m policy.train.make_default` into RUNS/stageK (stage 0 with `--minutes` M0; stage k > 0
with `--init` stage k-1's best checkpoint, `--lr 3e-4`, and `--dagger` rounds 1..k); round k is
`python -m policy.train.dagger` by stage k-1's checkpoint into data/NAME-daggerK (NAME: the name of RUNS; seed
k-1, `--dagger-episodes` per task). `--extend` (head extensions, `policy.train.HEAD_EXTENSIONS`, e.g.
'{"pair_frame": true, "object_frames": true}') is the last stage's `--config`: it fine-tunes into the
larger head. The commands it runs are printed as it goes. A stage is done
when its card (RUNS/stageK/policy/best.json) exists; an interrupted stage or round resumes where it
stopped, so rerunning the same command after a stop loses nothing. The last stage's card sums every
stage's minutes and steps (`minutes_total`); DAgger rounds are data collection, outside the budget,
as the demonstrations are. `--install` copies the last stage to policy/checkpoints/policy.*.

The fine stage the executor uses beside the policy (`policy/checkpoints/fine.safetensors`) is its own
command (`python -m policy.train.fine`, docs/policy/descents.md).
"""
from __future__ import annotations

from common.cli import command_parser

import json
import shlex
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator


@dataclass(frozen=True)
class Recipe:
    """The stages' budgets (stage k > 0 fine-tunes stage k-1) and the DAgger rounds between them."""
    minutes: tuple[float, ...] = (60.0, 36.0, 40.0)
    dagger_episodes: int = 30          # per task and round
    fine_tune_lr: float = 3e-4
    threads: int | None = None         # torch threads of the stages (None: every core)
    workers: int = 2                   # DAgger processes
    tasks: str = "all"                 # the tasks of the DAgger rounds
    seed: int = 0
    config: str = "{}"                 # stage 0's policy config overrides (JSON)
    init_encoder: str | None = None    # stage 0's encoder start (None: make_default's, the committed grounder)
    extend: str = "{}"                 # the last stage's head extensions (JSON, policy.train.HEAD_EXTENSIONS)


def stage_dir(runs: Path, k: int) -> Path:
    return runs / f"stage{k}"


def dagger_dir(runs: Path, k: int, data: Path = Path("data")) -> Path:
    return data / f"{runs.name}-dagger{k}"


def checkpoint(runs: Path, k: int) -> Path:
    """Stage k's result as `policy.make_default` chose it (best.safetensors; last.safetensors without validation)."""
    run = stage_dir(runs, k) / "policy"
    return run / "best.safetensors" if (run / "best.safetensors").is_file() or not (run / "last.json").is_file() \
        else run / "last.safetensors"


def steps(runs: Path, data: str, recipe: Recipe, size: int, progress: bool) -> Iterator[tuple[str, list[str], Path]]:
    """The recipe's commands in order, each (module, arguments, the card that says it is done), made as
    they are reached (a stage's --init is the previous stage's checkpoint as it turned out)."""
    for k, minutes in enumerate(recipe.minutes):
        common = ["--data", data, "--minutes", f"{minutes:g}", "--size", str(size), "--trials", "0",
                  "--runs", str(stage_dir(runs, k)), "--seed", str(recipe.seed)]
        common += ["--threads", str(recipe.threads)] if recipe.threads else []
        common += [] if progress else ["--no-progress"]
        if not k:
            common += ["--config", recipe.config] + (["--init-encoder", recipe.init_encoder] if recipe.init_encoder else [])
        else:
            yield ("policy.train.dagger", [str(checkpoint(runs, k - 1)), "--out", str(dagger_dir(runs, k)),
                                     "--episodes", str(recipe.dagger_episodes), "--seed", str(k - 1),
                                     "--tasks", recipe.tasks, "--workers", str(recipe.workers)] + ([] if progress else ["--no-progress"]),
                   checkpoint(runs, k).with_suffix(".json"))
            common += ["--init", str(checkpoint(runs, k - 1)), "--lr", f"{recipe.fine_tune_lr:g}"]
            if k == len(recipe.minutes) - 1 and json.loads(recipe.extend):
                common += ["--config", recipe.extend]
            for j in range(1, k + 1):
                common += ["--dagger", str(dagger_dir(runs, j))]
        yield "policy.train.make_default", common, checkpoint(runs, k).with_suffix(".json")


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m policy.train.recipe", epilog=1)
    ap.add_argument("--data", default="data/demos", help="a dataset of python -m sim.generate (train/ and test/)")
    ap.add_argument("--runs", default="runs/recipe", help="where the stages go (RUNS/stageK)")
    ap.add_argument("--minutes", default=",".join(f"{m:g}" for m in Recipe.minutes),
                    help="comma-separated training minutes of the stages")
    ap.add_argument("--dagger-episodes", type=int, default=Recipe.dagger_episodes, help="DAgger episodes per task and round")
    ap.add_argument("--size", type=int, default=64, help="camera pixels of the caches and the encoder")
    ap.add_argument("--threads", type=int, help="torch threads of the stages (default: every core)")
    ap.add_argument("--workers", type=int, default=Recipe.workers, help="DAgger processes")
    ap.add_argument("--tasks", default=Recipe.tasks, help="the DAgger rounds' tasks (all, or comma-separated)")
    ap.add_argument("--seed", type=int, default=Recipe.seed)
    ap.add_argument("--config", default=Recipe.config, help="stage 0's policy config overrides as JSON")
    ap.add_argument("--init-encoder", metavar="GROUNDING_CHECKPOINT",
                    help="stage 0's encoder start (default: make_default's, the committed grounder; 'none': scratch)")
    ap.add_argument("--extend", default=Recipe.extend,
                    help="head extensions the last stage fine-tunes into, as JSON (e.g. '{\"pair_frame\": true}')")
    ap.add_argument("--install", action="store_true", help="copy the last stage into policy/checkpoints/")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        minutes = tuple(float(m) for m in args.minutes.split(","))
    except ValueError:
        minutes = ()
    if not minutes or min(minutes) <= 0:
        print(f"error: --minutes {args.minutes!r}: positive numbers, comma-separated", file=sys.stderr)
        return 2
    from policy.model import HEAD_EXTENSIONS
    try:
        extend = json.loads(args.extend)
    except json.JSONDecodeError:
        extend = None
    if not isinstance(extend, dict) or set(extend) - set(HEAD_EXTENSIONS) or (extend and len(minutes) < 2):
        print(f"error: --extend {args.extend!r}: a JSON object of {', '.join(HEAD_EXTENSIONS)}, for a recipe of "
              f"at least two stages", file=sys.stderr)
        return 2
    recipe = Recipe(minutes=minutes, dagger_episodes=args.dagger_episodes, threads=args.threads,
                    workers=args.workers, tasks=args.tasks, seed=args.seed, config=args.config,
                    init_encoder=args.init_encoder, extend=args.extend)
    runs = Path(args.runs)
    import importlib
    for module, command, done in steps(runs, args.data, recipe, args.size, not args.no_progress):
        if done.is_file():
            print(f"done: {module} ({done})")
            continue
        print(f"python -m {module} {' '.join(command)}", flush=True)
        code = importlib.import_module(module).main(command)
        if code:
            return code
    last = checkpoint(runs, len(minutes) - 1)
    card = json.loads(last.with_suffix(".json").read_text())
    card["recipe"] = "python -m policy.train.recipe " + shlex.join(argv if argv is not None else sys.argv[1:])
    print(f"policy: {last} ({card.get('minutes_total', card['minutes']):g} min, "
          f"{card.get('steps_total', card['steps'])} steps of training; card {last.with_suffix('.json')})")
    if args.install:
        from policy.train.make_default import CHECKPOINTS
        from common.checkpoints import write_card
        CHECKPOINTS.mkdir(exist_ok=True)
        shutil.copyfile(last, CHECKPOINTS / "policy.safetensors")
        write_card(CHECKPOINTS / "policy.safetensors", {k: v for k, v in card.items() if k != "sha256"})
        print(f"installed {CHECKPOINTS / 'policy.safetensors'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
