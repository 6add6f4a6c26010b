"""python -m integration.run_task: ground, plan, act, monitor and replan one task in physics.

    python -m integration.run_task                                  # the default task, learned + learned
    python -m integration.run_task --task compose_stack_four --seed 3 --out out/ep
    python -m integration.run_task --kinds block,block,bowl --goal "(and (in block1 bowl1) (in block2 bowl1))"
    python -m integration.run_task --scene my_scene.yaml --goal "(on block2 block1)" --record out/ep.html

Exit codes: 0 the goal holds (per the grounding and the simulator), 1 the episode failed (the
reason is printed), 2 bad input (unknown task or kind, a goal that does not parse or names an
unknown object, a bad scene file, a learned mode without its checkpoint).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_TASK = "stack_blocks"   # four actions: pick, put-on, pick, put-on


def parse_disturb(text: str | None) -> int | None:
    """`after=K` -> K."""
    if text is None:
        return None
    key, _, value = text.partition("=")
    if key != "after" or not value.isdigit() or int(value) < 1:
        raise ValueError(f"--disturb: expected after=K with K >= 1, got {text!r}")
    return int(value)


def build_parser() -> argparse.ArgumentParser:
    from integration.loop import LoopConfig
    from sim.tasks import composition_names, task_names
    ap = argparse.ArgumentParser(
        prog="python -m integration.run_task", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Ground, plan, act, monitor and replan one tabletop task in Drake physics.",
        epilog=f"tasks: {', '.join(task_names())}\ncompositions: {', '.join(composition_names())}\n\n"
               "exit codes: 0 success, 1 failed episode, 2 bad input")
    what = ap.add_argument_group("what to run (default: --task %s)" % DEFAULT_TASK)
    what.add_argument("--task", help="a task or composition by name")
    what.add_argument("--kinds", help="comma-separated object kinds of a seeded random scene (with --goal)")
    what.add_argument("--goal", help='goal over the scene\'s objects, e.g. "(and (on block2 block1) (open button1))"')
    what.add_argument("--scene", help="a scene file (YAML or JSON, sim.scene.SceneSpec) with --goal or --task")
    what.add_argument("--seed", type=int, default=0, help="scene and execution seed (default 0)")
    how = ap.add_argument_group("how")
    how.add_argument("--grounding", default="learned",
                     help="learned (the shipped grounder; the default) or oracle (the simulator's true atoms: the "
                          "privileged reference)")
    how.add_argument("--policy", default="learned",
                     help="learned (the shipped keypoint policy; the default) or expert (the motion-planning expert "
                          "on the simulator's poses: the privileged reference)")
    how.add_argument("--grounding-checkpoint", metavar="FILE",
                     help="learned grounding's checkpoint (default: grounding/checkpoints/grounder.safetensors)")
    how.add_argument("--policy-checkpoint", metavar="FILE",
                     help="learned policy's checkpoint (default: policy/checkpoints/policy.safetensors)")
    how.add_argument("--fine-checkpoint", metavar="FILE|none",
                     help="the learned policy's fine stage, which refines each action's first keypoint (policy.fine; "
                          "default: policy/checkpoints/fine.safetensors when there is one; none: without)")
    how.add_argument("--locator-checkpoint", metavar="FILE|none",
                     help="the grounder that places the learned policy's arguments, shown the whole scene (policy.learned; "
                          "default: policy/checkpoints/locator.safetensors, the grounder the policy was evaluated with; "
                          "none: the policy's own encoder)")
    how.add_argument("--belief", metavar="FILE|none",
                     help="fuse readings into a belief carried across the episode, with this fitted model "
                          "(integration.belief; default with learned grounding: integration/belief.json; none: "
                          "each reading stands alone, grounding from scratch)")
    how.add_argument("--inspect", action=argparse.BooleanOptionalAction, default=None,
                     help="move the wrist camera over a doubted atom that the next action or the goal needs, ground "
                          "again, and come back (integration.inspection; default: wherever there is a belief)")
    how.add_argument("--replans", type=int, default=LoopConfig.replans, help=f"replanning budget (default {LoopConfig.replans})")
    how.add_argument("--disturb", metavar="after=K", help="after the K-th successful action, move a random "
                     "movable object to a free spot (or drop what is held)")
    out = ap.add_argument_group("output")
    out.add_argument("--out", help="directory for log.jsonl and storyboard.png")
    out.add_argument("--record", help="write a self-contained Meshcat HTML recording here")
    out.add_argument("--viewer", action="store_true", help="show the episode live in Meshcat (prints the URL)")
    out.add_argument("--json", action="store_true", help="print one JSON object (the episode's result) instead of text")
    out.add_argument("-v", "--verbose", action="store_true", help="let Drake's informational log lines through")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from integration.artifacts import Printer
    from common.checkpoints import CheckpointError
    from integration.episode import BadInput, EpisodeSpec, quiet_drake, run_episode
    from integration.loop import LoopConfig

    if not args.verbose:
        quiet_drake()

    def bad(message: str) -> int:
        if args.json:
            print(json.dumps({"error": message, "exit": 2}))
        else:
            print(f"error: {message}", file=sys.stderr)
        return 2

    try:
        disturb = parse_disturb(args.disturb)
        config = LoopConfig(replans=args.replans, disturb_after=disturb, seed=args.seed)
    except ValueError as err:
        return bad(str(err))
    kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip()) if args.kinds else None
    task = args.task if (args.task or kinds or args.scene) else DEFAULT_TASK
    spec = EpisodeSpec(task=task, kinds=kinds, goal=args.goal, scene_file=args.scene, seed=args.seed,
                       grounding=args.grounding, policy=args.policy, grounding_checkpoint=args.grounding_checkpoint,
                       policy_checkpoint=args.policy_checkpoint, fine_checkpoint=args.fine_checkpoint,
                       locator_checkpoint=args.locator_checkpoint, belief=args.belief,
                       inspect=args.inspect)
    meshcat = None
    try:
        if args.viewer:
            from sim.viewer import start_meshcat
            meshcat = start_meshcat()
        listeners = () if args.json else (Printer(sys.stdout),)
        result = run_episode(spec, config, out=args.out, record=args.record, meshcat=meshcat, listeners=listeners)
    except (BadInput, CheckpointError) as err:      # a damaged, truncated or foreign checkpoint is bad input
        return bad(str(err))
    if args.json:
        print(json.dumps(result.to_dict()))
    elif args.out:
        print(f"wrote {Path(args.out) / 'log.jsonl'} and {Path(args.out) / 'storyboard.png'}"
              + (f" and {args.record}" if args.record else ""), file=sys.stderr)
    elif args.record:
        print(f"wrote {args.record}", file=sys.stderr)
    if args.viewer:
        try:
            input("viewer: press Enter to exit ")
        except EOFError:
            pass
    return 0 if result.success else 1


if __name__ == "__main__":
    sys.exit(main())
