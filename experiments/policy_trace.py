"""Closed-loop trials of one action with every keypoint the policy predicts set beside the expert's
label for the same state (the expert's keypoints for the action, from the live world where it starts).

    python experiments/policy_trace.py policy/checkpoints/policy.safetensors [--fine policy/checkpoints/fine.safetensors] \\
        [--locator policy/checkpoints/locator.safetensors] --action grasp --trials 6 [--seed-base 3000000] [--out FILE.md]

A trial is `policy.evaluate`'s (the same task, seed and success); each line gives a step's error
(cm, its x y z, degrees), the gripper (policy/expert), how far the hand was from the label and, for an
action of two or more arguments, where the label and the prediction lie horizontally from the last
argument (the target: pour's cup, put-in's rack): the label's distance out, the prediction's along and
across that direction (pour's two wrist rolls put the label 6 cm to one side or the other of the target).
The labels read the simulator (scoring only); the policy sees what it always sees.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import command_line, fail, publish

from common.seeds import CLOSED_LOOP_TEST
import sys

import numpy as np


def target_offsets(predicted, label, target) -> dict:
    """Horizontal offsets (cm) from `target`: the label's distance out, and the prediction's along and
    across the label's direction (left of it positive); empty when the label is over the target (< 1 mm)."""
    out = (np.asarray(label, float) - target)[:2]
    norm = float(np.linalg.norm(out))
    if norm < 1e-3:
        return {}
    u = out / norm
    d = (np.asarray(predicted, float) - target)[:2]
    return {"out_cm": 100 * norm, "along_cm": 100 * float(d @ u), "across_cm": 100 * float(u[0] * d[1] - u[1] * d[0])}


class Traced:
    """A KeypointPolicy that predicts with `policy` and records each prediction beside the expert's label."""

    def __init__(self, policy):
        self.policy = policy
        self.needs_observation = policy.needs_observation
        self.needs_types = getattr(policy, "needs_types", False)
        self.world = None
        self.labels: list = []
        self.rows: list[dict] = []

    def predict(self, observation, action, references, step, **types):
        from sim.expert import GENERATORS, Expert, Context
        from sim.keypoint import quaternion_to_matrix
        if step == 0:
            expert = Expert(self.world, seed=0, record=False)
            self.labels = [s.keypoint for s in GENERATORS[action.name](Context(expert, []), action.args)]
        pred = self.policy.predict(observation, action, references, step, **types)
        row = {"step": step, "done": pred.done, "gripper": pred.keypoint.gripper_open}
        if step < len(self.labels):
            label = self.labels[step]
            d = np.asarray(pred.keypoint.position) - label.position
            R, L = quaternion_to_matrix(pred.keypoint.quaternion), quaternion_to_matrix(label.quaternion)
            row.update(error_cm=100 * float(np.linalg.norm(d)), delta_cm=(100 * d).round(2).tolist(),
                       rotation_deg=float(np.degrees(np.arccos(np.clip((np.trace(R.T @ L) - 1) / 2, -1, 1)))),
                       label_gripper=label.gripper_open,
                       hand_cm=100 * float(np.linalg.norm(self.world.ee_pose().translation() - label.position)))
            if len(action.args) >= 2:
                target = np.asarray(self.world.object_pose(action.args[-1]).translation())
                row.update(target_offsets(pred.keypoint.position, label.position, target))
        self.rows.append(row)
        return pred


def trace(policy, action: str, trials: range, seed_base: int, attempts: int = 5) -> list[dict]:
    """Per trial: task, seed, success, cause and the traced rows (a trial whose expert prefix fails
    `attempts` times is left out)."""
    from policy.evaluate.cli import select_tasks
    from policy.evaluate.trials import PrefixFailure, action_tasks, attempt, trial_seed
    from policy.executor import PolicyExecutor
    traced = Traced(policy)
    execute = PolicyExecutor.execute

    def watched(self, world, *args, **kwargs):
        traced.world = world
        return execute(self, world, *args, **kwargs)

    table = action_tasks(select_tasks("tasks"))
    users = table[action]
    out = []
    PolicyExecutor.execute = watched
    try:
        for i in trials:
            task = users[i % len(users)]
            for k in range(attempts):        # a failed expert prefix is retried on the next seed, as policy.evaluate does
                traced.rows = []
                seed = trial_seed(seed_base, i, k)
                try:
                    result, _ = attempt(task, action, seed, traced)
                    break
                except PrefixFailure:
                    continue
            else:
                continue
            out.append({"trial": i, "task": task, "seed": seed, "success": result["success"], "cause": result["cause"],
                        "rows": list(traced.rows)})
    finally:
        PolicyExecutor.execute = execute
    return out


def markdown(traces: list[dict], command: str) -> str:
    lines = [f"Regenerate: `{command}`", ""]
    for t in traces:
        lines.append(f"- {t['task']} seed {t['seed']}: {'success' if t['success'] else 'failure (' + str(t['cause']) + ')'}")
        for r in t["rows"]:
            if "error_cm" in r:
                lines.append(f"  - step {r['step']}: {r['error_cm']:.2f} cm {r['delta_cm']}, {r['rotation_deg']:.1f} deg, "
                             f"gripper {'open' if r['gripper'] else 'closed'}/{'open' if r['label_gripper'] else 'closed'}, "
                             f"done {r['done']:.2f}, hand {r['hand_cm']:.1f} cm from the label"
                             + (f"; from the target: label {r['out_cm']:.1f} cm out, predicted {r['along_cm']:.1f} along, "
                                f"{r['across_cm']:.1f} across" if "out_cm" in r else ""))
            else:
                lines.append(f"  - step {r['step']}: past the expert's keypoints, done {r['done']:.2f}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("checkpoint")
    ap.add_argument("--fine", help="a fine-stage checkpoint (policy.fine)")
    ap.add_argument("--locator", help="a grounder that places the arguments from the whole scene (policy.learned)")
    ap.add_argument("--action", required=True)
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--seed-base", type=int, default=CLOSED_LOOP_TEST)
    ap.add_argument("--out", help="write the Markdown here (default: print it)")
    args = ap.parse_args(argv)
    from policy.evaluate.trials import ACTIONS, quiet_drake
    from policy import load_policy
    from sim.dataset import DatasetError
    if args.action not in ACTIONS:
        print(f"error: --action: one of {', '.join(ACTIONS)}, got {args.action!r}", file=sys.stderr)
        return 2
    quiet_drake()
    try:
        policy = load_policy(args.checkpoint, fine=args.fine, locator=args.locator)
    except DatasetError as err:
        return fail(err)
    text = markdown(trace(policy, args.action, range(args.trials), args.seed_base),
                    command_line(__file__, argv))
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())
