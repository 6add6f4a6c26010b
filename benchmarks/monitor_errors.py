"""How well the executor's effects monitor (`policy.monitor`) tells an action done from undone: the
learned policy's first attempts at an action, then the grounder's probabilities of its add effects on
the final observation against the simulator's truth.

    python benchmarks/monitor_errors.py [--action slide-on] [--trials 90] [--seed-base 5000000] \\
        [--thresholds 0.3,0.5,0.7,0.9] [--workers 2] [--out FILE.md] [--jsonl FILE]

Each trial is `policy.evaluate`'s (the same tasks round-robin, scenes, expert prefix and seeds, a failed
prefix retried on the next seed) with the committed policy, fine stage and locator (its
positions refined for the policy's `REFINED_ACTIONS`, as `policy.evaluate` does) and the executor's
defaults but `retries` 0, so it is the first attempt that is judged. The monitor is the
grounder of `--locator` (`policy.monitor.load_monitor`, `judge`), on the cameras' images only; success is the
simulator's (the action's add and delete effects hold). A row per threshold: the failed attempts it
judges done (no second attempt: missed) and the successful ones it judges undone (tried again). The
default seeds are the validation trials' (5,000,000+), not the test's.
"""
from __future__ import annotations

from policy import DEFAULT_CHECKPOINT, DEFAULT_FINE, DEFAULT_LOCATOR

from common.cli import command_parser

from common.report import command_line, publish

from common.seeds import VALIDATION
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

POLICY, FINE, LOCATOR = str(DEFAULT_CHECKPOINT), str(DEFAULT_FINE), str(DEFAULT_LOCATOR)


def run_trial(job: tuple) -> dict:
    """One first attempt: (trial, task, action, seed base, policy, fine, locator) -> its seed, success and
    the monitor's probability of each add effect (None where every seed's expert prefix failed)."""
    import torch

    from planner import Action
    from policy.evaluate.cli import locator_refinement
    from policy.evaluate.trials import MAX_ATTEMPTS, PrefixFailure, attempt, quiet_drake, trial_seed
    from policy.monitor import load_monitor
    from sim.references import canonical_views
    from sim.tasks import get_task
    i, task_name, action_name, base, policy, fine, locator = job
    torch.set_num_threads(1)
    quiet_drake()
    for k in range(MAX_ATTEMPTS):
        seed = trial_seed(base, i, k)
        try:
            result, world = attempt(task_name, action_name, seed, policy, executor={"retries": 0}, fine=fine,
                                             locator=locator, locator_refine=locator_refinement(None, locator))
        except PrefixFailure:
            continue
        task = get_task(task_name)
        scene = task.scene(seed)
        action = Action.parse(result["action"])
        judged = load_monitor(locator).judge(world.observe(), action, task.objects(scene),
                                             dict(canonical_views(scene, seed=seed)))
        return {"trial": i, "task": task_name, "seed": seed, "success": bool(result["success"]),
                "p": {str(a): round(v, 4) for a, v in judged.probabilities.items()}, "unseen": list(judged.unseen),
                "rises": {a: None if v != v else round(v, 4) for a, v in judged.rises.items()}}
    return {"trial": i, "task": task_name, "seed": None, "success": None, "p": {}, "unseen": [], "rises": {}}


def judged_done(trial: dict, threshold: float, seen: bool = True) -> bool:
    """The monitor's verdict at `threshold`: every judged add effect at least that likely and, with
    `seen`, every argument that stands seen standing (`grounding.refine.RISE`)."""
    return not (seen and trial.get("unseen")) and all(v >= threshold for v in trial["p"].values())


def markdown(trials: list[dict], thresholds: list[float], command: str, action: str, base: int) -> str:
    from grounding.refine import RISE
    t = [x for x in trials if x["success"] is not None]
    good, bad = [x for x in t if x["success"]], [x for x in t if not x["success"]]
    lines = [f"# The effects monitor on {action}'s first attempts: failures judged done, successes judged undone", "",
             f"Regenerate: `{command}`", "",
             f"{len(t)} trials (seeds {base:,} + trial), the learned policy's first attempt each (`retries` 0): "
             f"{len(good)} succeeded, {len(bad)} failed (the simulator's truth). The monitor judges the action done "
             "when every add effect has at least the threshold's probability by the grounder, on the cameras' images, "
             "and (the monitor's default; rows marked *probabilities only* without it) every argument of a kind that "
             "stands was seen standing where the grounder located it (`grounding.refine.RISE`).",
             "", "| threshold | check | failures judged done (not tried again) | successes judged undone (tried again) |",
             "|---|---|---|---|"]
    for th in thresholds:
        for seen in (False, True):
            missed = [x for x in bad if judged_done(x, th, seen)]
            retried = [x for x in good if not judged_done(x, th, seen)]
            lines.append(f"| {th:g} | {'seen standing too' if seen else 'probabilities only'} | "
                         f"{len(missed)}/{len(bad)} | {len(retried)}/{len(good)} |")
    lines += ["", "Failed first attempts (trial: the add effects' probabilities; arguments not seen standing):", ""]
    lines += [f"- {x['trial']} (seed {x['seed']:,}): " + ", ".join(f"{a} {v:.2f}" for a, v in x["p"].items())
              + ("; not seen: " + ", ".join(x["unseen"]) if x.get("unseen") else "") for x in bad]
    for label, group in (("successful", good), ("failed", bad)):
        heights = sorted(100 * v for x in group for v in x.get("rises", {}).values() if v is not None)
        if heights:
            low = ", ".join(f"{h:.1f}" for h in heights[:4])
            lines += ["", f"How high the colour part of each argument that stands rises above the table in the {label} "
                      f"attempts (cm; `grounding.refine.RISE` is {100 * RISE:g}): lowest {low}; median "
                      f"{heights[len(heights) // 2]:.1f} of {len(heights)}."]
    unseen_good = [x for x in good if x.get("unseen")]
    if unseen_good:
        lines += ["", "Successful first attempts with an argument not seen standing: "
                  + ", ".join(f"{x['trial']} ({', '.join(x['unseen'])})" for x in unseen_good) + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("--action", default="slide-on")
    ap.add_argument("--trials", type=int, default=90)
    ap.add_argument("--seed-base", type=int, default=VALIDATION)
    ap.add_argument("--thresholds", default="0.3,0.5,0.7,0.9", help="comma-separated probabilities in (0, 1)")
    ap.add_argument("--policy", default=POLICY)
    ap.add_argument("--fine", default=FINE)
    ap.add_argument("--locator", default=LOCATOR, help="the grounder that locates and judges")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", help="write the Markdown here (default: print it)")
    ap.add_argument("--jsonl", help="and every trial as a JSON line here")
    args = ap.parse_args(argv)
    from policy.evaluate.trials import ACTIONS, action_tasks
    from policy.evaluate.cli import select_tasks
    try:
        thresholds = [float(x) for x in args.thresholds.split(",") if x.strip()]
    except ValueError:
        thresholds = []
    if not thresholds or not all(0.0 < x < 1.0 for x in thresholds):
        print(f"error: --thresholds: comma-separated probabilities in (0, 1), got {args.thresholds!r}", file=sys.stderr)
        return 2
    if args.action not in ACTIONS or args.trials < 1 or args.workers < 1:
        print(f"error: --action one of {', '.join(ACTIONS)}; --trials and --workers at least 1", file=sys.stderr)
        return 2
    for flag, path in (("--policy", args.policy), ("--fine", args.fine), ("--locator", args.locator)):
        if not Path(path).is_file():
            print(f"error: {flag} {path}: no such file", file=sys.stderr)
            return 2
    tasks = action_tasks(select_tasks("tasks"))[args.action]
    jobs = [(i, tasks[i % len(tasks)], args.action, args.seed_base, args.policy, args.fine, args.locator)
            for i in range(args.trials)]
    from tqdm import tqdm
    with ProcessPoolExecutor(args.workers) as pool:
        trials = list(tqdm(pool.map(run_trial, jobs), total=len(jobs), desc="trials"))
    command = command_line(__file__, argv)
    text = markdown(trials, thresholds, command, args.action, args.seed_base)
    from common.files import atomic_write_text
    if args.jsonl:
        atomic_write_text(Path(args.jsonl), "".join(json.dumps(x) + "\n" for x in trials))
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())
