"""How precise a slide-on must be: the expert's own keypoints shifted off the push line, in closed loop.

    python experiments/push_tolerance.py [--across 0,1,1.5,2,3] [--along 0] [--end 0] [--trials 40] \\
        [--seed-base 6000000] [--workers 2] [--out docs/policy/push_tolerance.md] [--png FILE.png]

Each trial is `policy.evaluate`'s slide-on trial (the same task, scene and expert prefix, the seeds
`--seed-base` + trial, a failed prefix retried on the next seed) executed by `policy.executor.
PolicyExecutor` with the expert's keypoints (`policy.scripted.ExpertPolicy`), every one moved by
the same offset in the frame of the push at the action's start: `across` (cm, left of the line from
the block to the pad), and `along` it towards the pad: `along` for the first two keypoints (above
and behind the block) and `end` for the last two (the push's end and the lift after it). A row per offset: the successes, and those of the pushes that meet the block
corner-first (the push within 15 degrees of a diagonal of its square footprint: the block's
yaw relative to the push, mod 90, within 30-60 degrees), where a fist off the line turns the block.
The expert reads the simulator (privileged, as the sanity row of `policy.evaluate`); nothing here
is learned. The default seeds (6,000,000+) are neither the test (3,000,000+) nor the validation
(5,000,000+) trials'.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import command_line

from common.seeds import TOLERANCE
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TASK = "slide_block_to_target"
CORNER_DEG = 15.0       # a push within this of a diagonal of the block's footprint meets a corner first


def corner_angle(block_yaw: float, push_dir: float) -> float:
    """Degrees between a push (direction `push_dir`, rad) and the nearest diagonal of a square
    footprint of yaw `block_yaw` (rad): 0 corner-first, 45 face-first."""
    rel = np.degrees(block_yaw - push_dir) % 90.0
    return float(abs(rel - 45.0))


class Shifted:
    """`ExpertPolicy` with every keypoint of slide-on moved by (across, along first two, along last two) m
    in the frame of the push at the action's start."""

    def __init__(self, expert, across: float, along: float, end: float):
        self.expert, self.offsets = expert, (across, along, end)
        self.needs_observation = expert.needs_observation
        self.frame = None

    def predict(self, observation, action, references, step):
        from policy.executor import Prediction
        from sim.keypoint import Keypoint
        p = self.expert.predict(observation, action, references, step)
        if p.done >= 0.5:
            return p
        if step == 0:
            w = self.expert.world
            b, t = (np.asarray(w.object_pose(a).translation())[:2] for a in action.args[:2])
            u = (t - b) / np.linalg.norm(t - b)
            self.frame = (u, np.array([-u[1], u[0]]))
        u, v = self.frame
        across, along, end = self.offsets
        pos = np.asarray(p.keypoint.position, float).copy()
        pos[:2] += across * v + (along if step < 2 else end) * u
        return Prediction(Keypoint(pos, p.keypoint.quaternion, p.keypoint.gripper_open), p.done)


def run_trial(job: tuple[int, int, float, float, float]) -> dict:
    """One trial: (trial, seed base, across, along, end in m) -> its seed, success and corner angle."""
    from policy.evaluate.trials import EXPERT, MAX_ATTEMPTS, PrefixFailure, attempt, quiet_drake, trial_seed
    from policy.executor import PolicyExecutor
    i, base, across, along, end = job
    quiet_drake()
    seen = {}
    execute = PolicyExecutor.execute

    def shifted(self, world, action, *args, **kwargs):
        if action.name == "slide-on":
            b, t = (world.object_pose(a) for a in action.args[:2])
            d = (np.asarray(t.translation()) - b.translation())[:2]
            R = b.rotation().matrix()
            seen["corner"] = corner_angle(float(np.arctan2(R[1, 0], R[0, 0])), float(np.arctan2(d[1], d[0])))
            self.policy = Shifted(self.policy, across, along, end)
        return execute(self, world, action, *args, **kwargs)

    PolicyExecutor.execute = shifted
    try:
        for k in range(MAX_ATTEMPTS):
            seed = trial_seed(base, i, k)
            try:
                result, _ = attempt(TASK, "slide-on", seed, EXPERT)
                return {"trial": i, "seed": seed, "success": bool(result["success"]), "corner": seen["corner"]}
            except PrefixFailure:
                continue
    finally:
        PolicyExecutor.execute = execute
    return {"trial": i, "seed": None, "success": None, "corner": None}


def _floats(text: str, name: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"error: --{name}: comma-separated centimetres, got {text!r}") from None


def markdown(rows: list[dict], command: str, trials: int, base: int) -> str:
    lines = ["# How precise a slide-on must be: the expert's keypoints shifted off the push line", "",
             f"Regenerate: `{command}`", "",
             f"The expert's slide-on keypoints through the closed-loop executor, each moved by the same offset in the "
             f"frame of the push (across: left of the line from the block to the pad; along: towards the pad, for the "
             f"two keypoints behind the block, and end: for the push's end and the lift after it); {trials} scenes, "
             f"seeds {base:,}+. Corner-first: the push within {CORNER_DEG:g} degrees of a diagonal of the block's "
             "square footprint.", "",
             "| across (cm) | along (cm) | end (cm) | success | corner-first pushes | the others |", "|---|---|---|---|---|---|"]
    for r in rows:
        t = [x for x in r["trials"] if x["success"] is not None]
        corner = [x for x in t if x["corner"] <= CORNER_DEG]
        rest = [x for x in t if x["corner"] > CORNER_DEG]
        frac = lambda xs: f"{sum(x['success'] for x in xs)}/{len(xs)}"  # noqa: E731
        lines.append(f"| {r['across']:g} | {r['along']:g} | {r['end']:g} | {frac(t)} | {frac(corner)} | {frac(rest)} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from common.figures import save_figure
    lateral = [r for r in rows if r["along"] == 0 and r["end"] == 0]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for label, keep in (("all", lambda x: True), ("corner-first", lambda x: x["corner"] <= CORNER_DEG),
                        ("the others", lambda x: x["corner"] > CORNER_DEG)):
        xs, ys = [], []
        for r in lateral:
            t = [x for x in r["trials"] if x["success"] is not None and keep(x)]
            if t:
                xs.append(r["across"]); ys.append(100 * sum(x["success"] for x in t) / len(t))
        ax.plot(xs, ys, "o-", label=label)
    ax.set_xlabel("offset across the push line (cm)"); ax.set_ylabel("slide-on success (%)")
    ax.set_ylim(0, 105); ax.grid(alpha=0.3); ax.legend(); ax.set_title(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("--across", default="0,1,1.5,2,3", help="offsets across the push line, cm (comma-separated)")
    ap.add_argument("--along", default="0", help="offsets of the two keypoints behind the block towards the pad, cm")
    ap.add_argument("--end", default="0", help="offsets of the push's end (and the lift after it) towards the pad, cm")
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seed-base", type=int, default=TOLERANCE)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", help="write the Markdown here (default: print it)")
    ap.add_argument("--png", help="and the success against the offset across as a PNG")
    args = ap.parse_args(argv)
    if args.trials < 1 or args.workers < 1:
        print("error: --trials and --workers at least 1", file=sys.stderr)
        return 2
    combos = [(a, 0.0, 0.0) for a in _floats(args.across, "across")]
    combos += [(0.0, a, 0.0) for a in _floats(args.along, "along") if a]
    combos += [(0.0, 0.0, e) for e in _floats(args.end, "end") if e]
    jobs = [(i, args.seed_base, a / 100, b / 100, e / 100) for a, b, e in combos for i in range(args.trials)]
    from tqdm import tqdm
    with ProcessPoolExecutor(args.workers) as pool:
        done = list(tqdm(pool.map(run_trial, jobs), total=len(jobs), desc="trials"))
    rows = [{"across": a, "along": b, "end": e, "trials": done[k * args.trials:(k + 1) * args.trials]}
            for k, (a, b, e) in enumerate(combos)]
    command = command_line(__file__, argv)
    text = markdown(rows, command, args.trials, args.seed_base)
    if args.out:
        from common.files import atomic_write_text
        atomic_write_text(Path(args.out), text)
    if args.png:
        plot(rows, Path(args.png), "Expert slide-on, keypoints shifted across the push line")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
