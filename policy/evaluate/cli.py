"""python -m policy.evaluate: closed-loop success of a keypoint policy, per symbolic action.

    python -m policy.evaluate policy/checkpoints/policy.safetensors --actions all --trials 20 --out out/policy-eval
    python -m policy.evaluate expert --actions pick,push --trials 5 --out out/expert-eval   # the sanity row

A trial is `policy.evaluate.trials.attempt` (its seeds: `common.seeds`). `--range fit|validation|test`
(default validation; `common.seeds.TRIAL_RANGES`: 4,000,000, 5,000,000, 3,000,000 + trial) picks the
seed base: fit for anything fitted to trials, validation for every choice, test for the figures
reported. `--seed-base` may start elsewhere inside one of the three ranges; every seed of the run
(trials times retries) must stay in it (exit 2 otherwise).

Output in OUT: `trials/<action>/<i>.json` (one per trial, written atomically when it ends; a
rerun skips the trials present, and refuses an OUT made with another checkpoint, seed base,
range or task set), `results.json` (also `--json FILE`), `results.md` (beside the thesis's table
5.7), `success.png`, and `recordings/<action>/{success,failure}.html` (Meshcat, the first of each per
action; `--no-record` turns them off), and `index.html`, the run's page (`common.page`: the run's
command, code, machine and checkpoints, kept in runs.jsonl; the table and charts; a row per trial
with its detail and recording).
"""
from __future__ import annotations

from common.report import fail

import json
import sys
from pathlib import Path

from common.cli import add_config_flags, command_parser, config_flags
from common.pool import PoolError, add_pool_flags, pool_config, run_jobs
from common.seeds import DEFAULT_SPLIT, SPLITS, TRIAL_RANGES, SeedRangeError, one_range, split_of, trial_seed
from policy.evaluate.report import CONFIG_FILE, dataset_metrics, executor_options, report
from policy.evaluate.trials import (
    ACTIONS,
    EXPERT,
    MAX_ATTEMPTS,
    BadInput,
    action_tasks,
    check_seeds,
    checkpoint_id,
    default_stand,
    load,
    quiet_drake,
    run_trial,
)


def select_actions(text: str) -> list[str]:
    names = list(ACTIONS) if text.strip() == "all" else [a.strip() for a in text.split(",") if a.strip()]
    unknown = [a for a in names if a not in ACTIONS]
    if unknown or not names:
        raise BadInput(f"--actions: unknown action(s) {', '.join(unknown) or repr(text)}; "
                       f"known: all, {', '.join(ACTIONS)}")
    return names


def select_tasks(text: str) -> list[str]:
    from sim.tasks import composition_names, get_task, task_names
    groups = {"tasks": task_names(), "compositions": composition_names(), "all": task_names() + composition_names()}
    names: list[str] = []
    for t in (t.strip() for t in text.split(",")):
        for n in groups.get(t, [t] if t else []):
            try:
                get_task(n)
            except KeyError as err:
                raise BadInput(f"--tasks: {err.args[0]}") from None
            if n not in names:
                names.append(n)
    if not names:
        raise BadInput(f"--tasks {text!r}: no task")
    return names


def action_list(flag: str, value: str) -> list[str] | None:
    """A comma-separated list of actions (None for "all"; "none" or nothing: no action); BadInput naming `flag`."""
    if value == "all":
        return None
    names = [a for a in value.split(",") if a and a != "none"]
    unknown = [a for a in names if a not in ACTIONS]
    if unknown:
        raise BadInput(f"{flag}: unknown action(s) {', '.join(unknown)} (choose from {', '.join(ACTIONS)}, all or none)")
    return names


def locator_refinement(text: str | None, locator: str | None) -> bool | list:
    """--refine-locator's value as a run's `locator_refine` (False, True: every action, or a list of
    actions); None (not given): the policy's default actions when there is a locator."""
    from policy.learned import REFINED_ACTIONS
    if text is None:
        return list(REFINED_ACTIONS) if locator else False
    if text == "none":
        return False
    if not locator:
        raise BadInput("--refine-locator refines a --locator's positions: name the locator")
    if text == "all":
        return True
    names = [a for a in text.split(",") if a]
    unknown = [a for a in names if a not in ACTIONS]
    if unknown or not names:
        raise BadInput(f"--refine-locator: unknown action(s) {', '.join(unknown) or text!r} "
                       f"(choose from {', '.join(ACTIONS)}, or all, or none)")
    return names


def seed_range(split: str | None, seed_base: int | None, trials: int, attempts: int) -> tuple[int, str]:
    """(seed base, range) of a run from `--range` and `--seed-base` (either, both or neither: the
    default range's base); BadInput when the base lies in none of the three ranges, in another than
    `split`, or the run's seeds (`trials` times `attempts`) leave its range."""
    if seed_base is None:
        split = split or DEFAULT_SPLIT
        seed_base = TRIAL_RANGES[split]
    last = trial_seed(seed_base, max(trials, 1) - 1, attempts - 1)
    try:
        found = one_range([seed_base, last], TRIAL_RANGES, f"--seed-base {seed_base} (seeds {seed_base}..{last})")
    except SeedRangeError as err:
        raise BadInput(str(err)) from None
    if split is not None and found != split:
        raise BadInput(f"--seed-base {seed_base} lies in the {found} range, not --range {split} "
                       f"({TRIAL_RANGES[split]:,}+)")
    return seed_base, found


def prepare(out: Path, checkpoint: str, seed_base: int, tasks: list[str], max_attempts: int,
            executor: dict | None = None, fine: str | None = None, locator: str | None = None,
            locator_refine: bool | list = False, locator_stand: float = 0.0) -> dict:
    """OUT's configuration (`write_config` writes it; a rerun must match it). `executor`: the
    `ExecutorConfig` fields set (defaults left out); `fine`: a fine-stage checkpoint or None;
    `locator`: a grounding checkpoint locating the arguments, or None; `locator_refine`: its positions refined
    (True: every action's; a list: those actions'; False: none); `locator_stand`: with them, how high a standing
    kind's part must rise (kept where > 0; a run directory without it resumes without it)."""
    from dataclasses import asdict

    from policy.executor import ExecutorConfig
    executor = dict(executor or {})
    try:
        full = json.loads(json.dumps(asdict(ExecutorConfig(**executor))))     # tuples as JSON lists
    except (TypeError, ValueError) as err:
        raise BadInput(f"executor options: {err}") from None
    config = {"checkpoint": checkpoint, "checkpoint_id": checkpoint_id(checkpoint), "seed_base": seed_base,
              "range": split_of(seed_base, TRIAL_RANGES), "tasks": tasks, "max_attempts": max_attempts,
              "executor": executor, "executor_all": full, "fine": fine,
              "fine_id": checkpoint_id(fine) if fine else None, "action_tasks": action_tasks(tasks)}
    if locator:
        config.update(locator=locator, locator_id=checkpoint_id(locator))
    if locator_refine:
        config.update(locator_refine=True if locator_refine is True else list(locator_refine))
        if locator_stand > 0:
            config.update(locator_stand=float(locator_stand))
    path = out / CONFIG_FILE
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError:
            old = None
        if old is not None:
            kept = old.get("range") or split_of(old.get("seed_base", -1), TRIAL_RANGES)
            if kept != config["range"]:
                raise BadInput(f"--out {out}: holds trials of the {kept} range (seed base {old.get('seed_base')}), "
                               f"this run is {config['range']} (seed base {seed_base}): use another --out")
            old = {**old, "executor": executor_options(old), "fine_id": old.get("fine_id")}
            keys = ("checkpoint_id", "seed_base", "tasks", "max_attempts", "fine_id", "locator_id", "locator_refine",
                    "locator_stand")
            # every executor field where the run kept them (a default changed since the run counts, the same
            # executor asked for by other flags since a default changed does not), else the options it set
            keys += ("executor_all",) if "executor_all" in old else ("executor",)
            diff = [k for k in keys if old.get(k) != config.get(k)]
            if diff:
                raise BadInput(f"--out {out}: made with other {', '.join(diff)} "
                               f"({', '.join(f'{k}={old.get(k)!r}' for k in diff)}): use another --out")
    return config


def write_config(out: Path, config: dict) -> None:
    from common.files import atomic_write_text
    atomic_write_text(out / CONFIG_FILE, json.dumps(config, indent=1))


EXECUTOR_FLAGS = {
    "look_again": "the executor looks again up to N times on the way to each far keypoint of the --look-again-actions",
    "look_again_actions": "the actions that look again",
    "grip_in_place": "a predicted gripper change happens where the hand is",
    "one_change": "at most one gripper change after an action's first keypoint",
    "regrasp": "a grasp gone wrong (the hand stopped short, or closed on nothing) is undone and started over, up to N times",
    "retries": "an action of --retry-actions that the --locator grounder finds undone when the policy says done is "
               "started over, up to N times",
    "retry_actions": "the actions tried again",
    "square_push": "an empty fist turns its fingers across a push first",
}
"""The `ExecutorConfig` fields a run may set, and what each does (the flags: `common.cli`)."""


def main(argv: list[str] | None = None) -> int:
    from policy.executor import ExecutorConfig
    ap = command_parser(__doc__, prog="python -m policy.evaluate", epilog=2)
    ap.add_argument("checkpoint", metavar="CHECKPOINT",
                    help=f"a policy checkpoint (policy.load_policy), or '{EXPERT}' for the expert's keypoints")
    ap.add_argument("--actions", default="all", help=f"'all' or comma-separated names of: {', '.join(ACTIONS)}")
    ap.add_argument("--trials", type=int, default=20, help="trials per action (default 20)")
    ap.add_argument("--out", required=True, help="output directory (resumed when it exists)")
    ap.add_argument("--json", metavar="FILE", help="also write results.json here")
    ap.add_argument("--data", metavar="TEST_CACHE", help="a policy test cache: per-action dataset losses "
                    "(policy.train.dataset_losses), thesis table 5.7's dataset columns")
    ap.add_argument("--tasks", default="tasks", help="the tasks trials come from: tasks (the eleven, default), "
                    "compositions, all, or comma-separated names")
    ap.add_argument("--range", choices=SPLITS, default=None,
                    help=f"the seed range (default {DEFAULT_SPLIT}; test: the reported figures, once per shipped change)")
    ap.add_argument("--seed-base", type=int, default=None,
                    help="first trial seed, inside one of the ranges (default: the range's first, "
                         + ", ".join(f"{k} {v:,}" for k, v in TRIAL_RANGES.items()) + ")")
    ap.add_argument("--max-attempts", type=int, default=MAX_ATTEMPTS,
                    help=f"seeds tried per trial when the expert's prefix fails (default {MAX_ATTEMPTS})")
    add_pool_flags(ap, workers=1)
    add_config_flags(ap, ExecutorConfig, EXECUTOR_FLAGS)
    ap.add_argument("--fine", metavar="FINE_CHECKPOINT",
                    help="refine the policy's first keypoints with this fine stage (python -m policy.train.fine)")
    ap.add_argument("--locator", metavar="GROUNDER_CHECKPOINT",
                    help="locate the action's arguments with this grounder's `locate` (its own positions replace the "
                         "policy encoder's: anchors and pair geometry)")
    ap.add_argument("--refine-locator", nargs="?", const="all", default=None, metavar="A,B|all|none",
                    help="the actions whose --locator positions are first refined from the full-resolution frames "
                         "(grounding.refine; alone: all; default: the policy's, policy.learned.REFINED_ACTIONS)")
    ap.add_argument("--locator-stand", type=float, default=None, metavar="M",
                    help="refined arguments of types that stand must have a part rising this high above the table, "
                         "else they are sought where one does (grounding.refine.RefineConfig.stand; 0: not asked; "
                         "default: the policy's, grounding.refine.RISE)")
    ap.add_argument("--no-record", dest="record", action="store_false",
                    help="no Meshcat recordings (default: the first success and failure per action)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    command = "python -m policy.evaluate " + " ".join(argv if argv is not None else sys.argv[1:])
    out = Path(args.out)
    quiet_drake()
    try:
        if args.trials < 0 or args.workers < 1 or args.max_attempts < 1:
            raise BadInput("--trials must be >= 0, --workers and --max-attempts >= 1")
        args.refine_locator = locator_refinement(args.refine_locator, args.locator)
        if args.locator_stand is None:
            args.locator_stand = default_stand()
        if args.locator_stand < 0:
            raise BadInput(f"--locator-stand must be >= 0 (m), got {args.locator_stand:g}")
        if args.checkpoint != EXPERT:
            load(args.checkpoint, args.fine, args.locator, args.refine_locator, args.locator_stand)
        elif args.fine or args.locator:
            raise BadInput("--fine and --locator serve a learned policy, not the expert")
        tasks = select_tasks(args.tasks)
        actions = select_actions(args.actions)
        args.seed_base, _ = seed_range(args.range, args.seed_base, args.trials, args.max_attempts)
        check_seeds(args.seed_base, max(args.trials, 1), args.max_attempts)
        if args.retries < 0:
            raise BadInput("--retries must be >= 0")
        executor = config_flags(args, ExecutorConfig, EXECUTOR_FLAGS)
        for field in ("look_again_actions", "retry_actions"):
            if executor.get(field):
                action_list(f"--{field.replace('_', '-')}", ",".join(executor[field]))   # BadInput for an unknown one
            if field in executor and executor[field] is not None:
                executor[field] = list(executor[field])
        config = prepare(out, args.checkpoint, args.seed_base, tasks, args.max_attempts, executor, args.fine,
                         args.locator, args.refine_locator, args.locator_stand)
        dataset = dataset_metrics(args.checkpoint, args.data) if args.data else None
        write_config(out, config)
    except BadInput as err:
        return fail(err)
    from common.page import add_run, run_record
    from policy.evaluate.report import RUNS_FILE
    add_run(out / RUNS_FILE, run_record(command, [p for p in (args.checkpoint, args.fine, args.locator)
                                                  if p and p != EXPERT]))
    table = config["action_tasks"]
    if dataset is not None and isinstance(dataset, str):
        print(dataset)
    unused = [a for a in actions if not table.get(a)]
    if unused:
        print(f"not used by the tasks ({args.tasks}): {', '.join(unused)}")
    jobs, done = [], 0
    for a in actions:
        users = table.get(a) or []
        for i in range(args.trials if users else 0):
            path = out / "trials" / a / f"{i:04d}.json"
            if path.is_file():
                done += 1
                continue
            jobs.append({"action": a, "trial": i, "task": users[i % len(users)], "seed_base": args.seed_base,
                         "max_attempts": args.max_attempts, "checkpoint": args.checkpoint, "path": str(path),
                         "executor": executor, "fine": args.fine, "locator": args.locator,
                         "locator_refine": args.refine_locator, "locator_stand": args.locator_stand,
                         "recordings": str(out / "recordings" / a) if args.record else None})
    where = f"Ray at {args.ray}" if args.ray else f"{args.workers} worker(s)"
    print(f"{len(jobs)} trials to run ({done} already done), {where}", flush=True)
    from tqdm import tqdm
    ok = failed = 0

    def status(r):
        nonlocal ok, failed
        ok += r["success"] is True
        failed += r["success"] is False
        return {"success": ok, "failed": failed}
    try:
        for r in run_jobs(run_trial, jobs, pool_config(args, max_tasks_per_child=20), "trials", not args.no_progress,
                          status=status):
            if r["status"] != "ok":
                tqdm.write(f"  {r['action_name']} trial {r['trial']} ({r['task']}): {r['cause']}: {r['message'][:200]}")
    except PoolError as err:
        return fail(err)
    results = report(out, config, command, Path(args.json) if args.json else None, dataset)
    for a in actions:
        s = results["per_action"].get(a)
        if s is None:
            print(f"{a:12s} not used")
        elif s["trials"]:
            fails = ", ".join(f"{c} {n}" for c, n in s["failures"].items())
            print(f"{a:12s} {s['successes']:3d}/{s['trials']:<3d} {s['rate']:6.1%}  {fails}")
        elif s["prefix_failed_trials"]:
            print(f"{a:12s} no trial reached the action ({s['prefix_failed_trials']} trial(s): "
                  f"{', '.join(f'{c} {n}' for c, n in s['prefix_failures'].items())})")
        else:
            print(f"{a:12s} not run")
    mean = results["mean_success"]
    print(f"mean success {'-' if mean is None else f'{mean:.1%}'}; wrote {out / 'results.md'}, "
          f"{out / 'results.json'}, {out / 'success.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
