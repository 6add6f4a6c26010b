"""How long one prediction of the learned policy takes on this CPU: `LearnedPolicy.predict` on a live
observation (a task's scene with the dataset's cameras, rendered once), the coarse network alone and
with the fine stage's refinement (the first keypoint, the one after the approach, a later one that is
not refined), and those again with the locator (a grounder placing the arguments from the whole
scene, `policy.learned`; `--locator none`: without those rows), then the first keypoint of the first
action of `--refined-task` whose located positions the policy refines by default (slide-on's,
`policy.learned.REFINED_ACTIONS`) and the executor's check of that action's effects by the same grounder
(`policy.monitor`: once, when the policy says a slide is done), median and 90th percentile over repeats;
rendering the observation is not counted.

    python benchmarks/policy_latency.py [--policy policy/checkpoints/policy.safetensors] \\
        [--fine policy/checkpoints/fine.safetensors] [--locator policy/checkpoints/locator.safetensors|none] \\
        [--task stack_blocks] [--refined-task slide_block_to_target] [--repeats 30] [--threads 1] [--out FILE.md]
"""
from __future__ import annotations

from policy import DEFAULT_CHECKPOINT, DEFAULT_FINE, DEFAULT_LOCATOR

from common.cli import command_parser

from common.report import fail, publish

from common.seeds import VALIDATION
import shlex
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def timed(call, repeats: int) -> np.ndarray:
    """Milliseconds of `repeats` calls of `call()` (after one warm-up call)."""
    call()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        out.append(1000 * (time.perf_counter() - t0))
    return np.asarray(out)


def timings(policy, observation, action, references, step: int, repeats: int) -> np.ndarray:
    """Milliseconds of `repeats` calls of policy.predict (after one warm-up call)."""
    return timed(lambda: policy.predict(observation, action, references, step), repeats)


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("--policy", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--fine", default=str(DEFAULT_FINE))
    ap.add_argument("--locator", default=str(DEFAULT_LOCATOR),
                    help="a grounder that places the arguments (rows with it); none: no such rows")
    ap.add_argument("--task", default="stack_blocks")
    ap.add_argument("--refined-task", default="slide_block_to_target",
                    help="a task with an action whose located positions are refined (a row with the locator)")
    ap.add_argument("--seed", type=int, default=VALIDATION)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the closed loop's)")
    ap.add_argument("--out", help="also write the Markdown table here")
    args = ap.parse_args(argv)
    import torch
    from policy import load_policy
    from policy.evaluate.trials import camera_config, quiet_drake
    from sim.dataset import DatasetError
    from sim.references import canonical_views
    from sim.tasks import SETTLE, TaskError, get_task, plan_for
    from sim.world import World, WorldConfig
    torch.set_num_threads(args.threads)
    quiet_drake()
    try:
        if args.repeats < 1:
            raise ValueError("--repeats: at least 1")
        coarse = load_policy(args.policy)
        fine = load_policy(args.policy, fine=args.fine)
        locator = None if args.locator == "none" else load_policy(args.policy, fine=args.fine, locator=args.locator)
        task = get_task(args.task)
        scene = task.scene(args.seed)
        refined_task = get_task(args.refined_task) if locator is not None else None
    except (DatasetError, TaskError, ValueError, KeyError) as err:
        return fail(err)
    world = World(scene, WorldConfig(cameras=camera_config(coarse)))
    world.step(SETTLE)
    action = plan_for(task, scene, world.snapshot())[0]
    refs = dict(canonical_views(scene, seed=args.seed))
    obs = world.observe()
    stage = fine.fine
    rows = [("coarse network alone", coarse, 0)]
    for step, what in ((0, "first keypoint"), (1, "after the approach"), (2, "a later keypoint")):
        refined = stage.corrects(action.name, step)
        rows.append((f"with the fine stage, {what} ({'refined' if refined else 'not refined'})", fine, step))
    if locator is not None:
        rows += [(f"{label}, located by the grounder", locator, step) for label, _, step in rows[1:]]
    lines = [f"# One prediction of the learned policy ({args.threads} torch thread(s), this machine's CPU)", "",
             "Regenerate: `python benchmarks/policy_latency.py " + " ".join(map(shlex.quote, argv if argv is not None else sys.argv[1:])) + "`",
             "", f"`{action}` in {args.task} (seed {args.seed}), {len(obs.cameras)} cameras at "
             f"{next(iter(obs.cameras.values())).rgb.shape[0]} px, {len(refs)} objects, {args.repeats} repeats; rendering not counted.", "",
             "| prediction | median ms | p90 ms |", "|---|---|---|"]
    for label, policy, step in rows:
        t = timings(policy, obs, action, refs, step, args.repeats)
        lines.append(f"| {label} | {np.median(t):.1f} | {np.percentile(t, 90):.1f} |")
    if refined_task is not None:
        scene2 = refined_task.scene(args.seed)
        world2 = World(scene2, WorldConfig(cameras=camera_config(coarse)))
        world2.step(SETTLE)
        chosen = [a for a in plan_for(refined_task, scene2, world2.snapshot()) if locator.refines(a.name)]
        if chosen:
            refs2, obs2 = dict(canonical_views(scene2, seed=args.seed)), world2.observe()
            objects = refined_task.objects(scene2)              # the types the executor gives (`needs_types`)
            types = {"types": objects} if locator.needs_types else {}
            t = timed(lambda: locator.predict(obs2, chosen[0], refs2, 0, **types), args.repeats)
            lines.append(f"| `{chosen[0]}` in {args.refined_task}: with the fine stage, first keypoint, located by the "
                         f"grounder and refined (grounding.refine) | {np.median(t):.1f} | {np.percentile(t, 90):.1f} |")
            from policy.monitor import load_monitor
            monitor = load_monitor(args.locator)
            t = timed(lambda: monitor.holds(obs2, chosen[0], objects, refs2), args.repeats)
            lines.append(f"| `{chosen[0]}`'s effects judged by the grounder (policy.monitor; once, when the policy says "
                         f"it is done; not a prediction) | {np.median(t):.1f} | {np.percentile(t, 90):.1f} |")
    text = "\n".join(lines) + "\n"
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())
