"""python -m policy.train.descents: samples of the keypoint after an action's approach, from a hand that
reached the approach only roughly (training data of a two-step fine stage, `policy.fine --steps 2`).

    python -m policy.train.descents --out data/fine/descents --episodes 20 [--tasks all] [--per-action 3] \\
        [--noise 0.015] [--rotation-noise-deg 8] [--workers 2] [--seed 0]

Why: the policy predicts every keypoint after an action's first one relative to the hand, so the
descent onto a drawer's handle or a block repeats the approach's error (median 0.6 cm, p90 up to 4 cm
after the fine stage; a drawer's bar takes about 5 mm along the fingers). From the approach the wrist
camera sees the target about 10 cm away, at 2-3 mm a pixel: a second look there can do better.

An episode (task, seed = `sim.generate.episode_seed(seed, "descents", task, index, attempt)`, a split
of its own): the task's scene with the dataset's cameras, a plan from its true state, and the expert
executing it. Before each action of `policy.fine.FINE_ACTIONS` whose second keypoint is a straight move
from its first, the expert's keypoints for it are computed from the live world; then `per_action`
times the hand transits to the first keypoint moved by `noise` per axis (normal, its norm clipped at
`noise_max`) and turned by `rotation_noise_deg` (about a random axis, clipped at `rotation_noise_max`),
as the policy leaves it, and the observation there is recorded with the expert's second keypoint as
its label (`step` 1). A transit that fails is skipped; one that moves any object by more than
`moved_tolerance` (what the hand holds aside) ends the episode's sampling (the labels assume the objects in place). Then the
expert executes the action from wherever the hand is, and the episode goes on.

Observations are only what the robot has (images, calibration); the expert's keypoint labels them.
Each episode is a shard (OUT/shards/<task>_<index>.npz, atomic, kept when it exists: resumable);
the fine cache (`policy.fine.FineCache`, with a `step` array, `frame` -1) is assembled from every
shard at the end, `index.json` last.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim.generate import GenerationConfig

SPLIT = "descents"
ARRAYS = ("rgb", "depth", "K", "X_WC", "keypoint", "action", "references", "count", "step")


@dataclass(frozen=True)
class DescentConfig:
    per_action: int = 3               # perturbed approaches recorded before each action
    noise: float = 0.015              # m per axis, normal
    noise_max: float = 0.04           # m: the norm clipped here
    rotation_noise_deg: float = 8.0   # normal angle about a random axis
    rotation_noise_max: float = 25.0
    moved_tolerance: float = 0.01     # m: an object moved more than this by a transit ends the sampling
    seed: int = 0
    size: int = GenerationConfig.size          # the cameras: the dataset's
    cameras: tuple[str, ...] = GenerationConfig.cameras

    def __post_init__(self):
        object.__setattr__(self, "cameras", tuple(self.cameras))
        if self.per_action < 1:
            raise ValueError(f"--per-action: at least 1, got {self.per_action}")
        if self.noise < 0 or self.noise_max <= 0 or self.rotation_noise_deg < 0 or self.moved_tolerance <= 0:
            raise ValueError("DescentConfig: noise >= 0, noise_max > 0, rotation_noise_deg >= 0, moved_tolerance > 0")


def descent_actions() -> tuple[str, ...]:
    from policy.fine import FINE_ACTIONS
    return FINE_ACTIONS


def perturbed(keypoint, rng: np.random.Generator, config: DescentConfig):
    """`keypoint` (sim.keypoint.Keypoint) moved and turned as `DescentConfig` says."""
    from policy.train.fine import random_rotation
    from sim.keypoint import Keypoint, matrix_to_quaternion
    n = rng.normal(0.0, config.noise, 3) if config.noise > 0 else np.zeros(3)
    norm = np.linalg.norm(n)
    if norm > config.noise_max:
        n *= config.noise_max / norm
    R = random_rotation(rng, config.rotation_noise_deg, config.rotation_noise_max) @ keypoint.rotation()
    return Keypoint(np.asarray(keypoint.position, float) + n, matrix_to_quaternion(R), keypoint.gripper_open)


def episode(task_name: str, seed: int, config: DescentConfig = DescentConfig()) -> tuple[dict, dict]:
    """One episode's samples ({array name: stacked rows}, possibly empty) and its summary. Raises
    sim.motion.MotionFailure when the scene cannot be built or planned."""
    from policy.model import actions
    from sim.expert import GENERATORS, Expert, Context
    from sim.generate import start_episode
    from sim.motion import MotionFailure
    from sim.predicates import true_atoms
    from sim.references import canonical_views

    gen = GenerationConfig(size=config.size, cameras=config.cameras)
    start = start_episode(task_name, seed, gen)
    scene, world, plan = start.scene, start.world, start.plan
    refs = canonical_views(scene, gen.reference_size, seed)
    expert = Expert(world, start.atoms, seed=seed, record=False)
    rng = np.random.default_rng([seed, 23])
    names = [o.name for o in scene.objects]
    wanted = descent_actions()
    rows: dict[str, list] = {k: [] for k in ARRAYS}
    summary = {"task": task_name, "seed": seed, "plan": [str(a) for a in plan], "samples": {}, "skipped": 0, "end": "plan"}

    def positions() -> np.ndarray:
        snap = world.snapshot()
        return np.stack([snap.objects[n].pose[:3, 3] for n in names])

    sampling = True
    for i, action in enumerate(plan):
        then = list(plan[i + 1:])
        if sampling and action.name in wanted:
            try:
                segments = GENERATORS[action.name](Context(expert, then), action.args)
            except MotionFailure as err:
                summary["end"] = f"expert_{err.cause}"
                break
            if len(segments) > 1 and segments[1].linear:
                kp0, kp1 = segments[0].keypoint, segments[1].keypoint
                held = {a.args[0] for a in true_atoms(world.snapshot()) if a.name == "holding"}
                still = [k for k, n in enumerate(names) if n not in held]     # what the hand carries moves with it
                before = positions()[still]
                for _ in range(config.per_action):
                    try:
                        expert.motion.move_to_keypoint(perturbed(kp0, rng, config), False)
                    except MotionFailure:
                        summary["skipped"] += 1
                        continue
                    if still and np.linalg.norm(positions()[still] - before, axis=1).max() > config.moved_tolerance:
                        sampling = False            # a transit touched something: the labels no longer hold
                        summary["end_sampling"] = f"moved before {action}"
                        break
                    obs = world.observe()
                    ims = [obs.cameras[c] for c in gen.cameras]
                    rows["rgb"].append(np.stack([im.rgb for im in ims]))
                    rows["depth"].append(np.stack([np.round(im.depth * 1000).clip(0, 65535).astype(np.uint16) for im in ims]))
                    rows["K"].append(np.stack([im.K for im in ims]).astype(np.float32))
                    rows["X_WC"].append(np.stack([im.X_WC for im in ims]).astype(np.float32))
                    rows["keypoint"].append(np.r_[kp1.position, kp1.quaternion, float(kp1.gripper_open)].astype(np.float32))
                    rows["action"].append(actions().index(action.name))
                    args = list(action.args[:2])
                    ref = np.zeros((2, gen.reference_size, gen.reference_size, 3), np.uint8)
                    ref[:len(args)] = np.stack([refs[a] for a in args])
                    rows["references"].append(ref)
                    rows["count"].append(len(args))
                    rows["step"].append(1)
                    summary["samples"][action.name] = summary["samples"].get(action.name, 0) + 1
        try:
            expert.execute([action], then=then)
        except MotionFailure as err:
            summary["end"] = f"expert_{err.cause}"
            break
    summary["cameras"] = list(gen.cameras)
    summary["size"] = gen.size
    return ({k: np.asarray(v) for k, v in rows.items()} if rows["keypoint"] else {}), summary


def _run(job: dict) -> dict:
    """One episode into its shard (skipped when the shard exists); never raises."""
    from policy.evaluate.trials import quiet_drake
    from sim.generate import episode_seed
    from sim.motion import MotionFailure
    quiet_drake()
    path = Path(job["path"])
    if path.is_file():
        return {"file": str(path), "status": "exists"}
    config = DescentConfig(**job["config"])
    t0 = time.perf_counter()
    failures = []
    for attempt in range(5):
        seed = episode_seed(config.seed, SPLIT, job["task"], job["index"], attempt)
        try:
            rows, summary = episode(job["task"], seed, config)
        except MotionFailure as err:
            failures.append({"seed": seed, "cause": err.cause})
            continue
        if not rows:
            failures.append({"seed": seed, "cause": "no samples"})
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.tmp.npz")
        np.savez(tmp, summary=np.array(json.dumps(summary)), **rows)
        tmp.replace(path)
        return {"file": str(path), "status": "ok", "samples": int(len(rows["keypoint"])),
                "seconds": round(time.perf_counter() - t0, 2)}
    return {"file": str(path), "status": "dropped", "failures": failures}


def assemble(out: str | Path) -> Path:
    """The fine cache at `out` from every shard under OUT/shards (episode numbers in shard order)."""
    from policy.fine import FORMAT
    from policy.train.fine import INDEX
    from common.files import atomic_npy
    from sim.dataset import DatasetError
    from common.files import atomic_write_text
    out = Path(out)
    shards = sorted((out / "shards").glob("*.npz"))
    if not shards:
        raise DatasetError(f"{out}/shards: no episodes collected")
    parts: dict[str, list] = {k: [] for k in (*ARRAYS, "episode", "frame")}
    tasks, cameras, size, actions_ = [], None, None, set()
    for e, path in enumerate(shards):
        try:
            with np.load(path) as z:
                summary = json.loads(str(z["summary"]))
                rows = {k: z[k] for k in ARRAYS}
        except (OSError, ValueError, KeyError) as err:
            raise DatasetError(f"{path}: unreadable shard ({err}); delete it to collect it again") from None
        if cameras is None:
            cameras, size = summary["cameras"], summary["size"]
        elif (summary["cameras"], summary["size"]) != (cameras, size):
            raise DatasetError(f"{path}: cameras {summary['cameras']} at {summary['size']} px, the others' "
                               f"{cameras} at {size} px")
        n = len(rows["keypoint"])
        for k in ARRAYS:
            parts[k].append(rows[k])
        parts["episode"].append(np.full(n, e))
        parts["frame"].append(np.full(n, -1))
        tasks += [summary["task"]] * n
        actions_.update(summary["samples"])
    out.mkdir(parents=True, exist_ok=True)
    for k, v in parts.items():
        atomic_npy(out / f"{k}.npy", np.concatenate(v))
    atomic_write_text(out / INDEX, json.dumps({"format": FORMAT, "frames": None, "source": str(out / "shards"),
                                               "cameras": cameras, "size": int(size), "tasks": tasks,
                                               "arrays": list(parts), "actions": sorted(actions_), "steps": [1]},
                                              indent=1))
    return out


def collect(out: str | Path, tasks: list[str], episodes: int, config: DescentConfig = DescentConfig(),
            workers: int = 1, progress: bool = True) -> dict:
    """`episodes` episodes of each task into shards (resumable), then the fine cache; OUT/summary.json."""
    from common.pool import map_jobs
    from common.files import atomic_write_text
    out = Path(out)
    jobs = [{"task": t, "index": i, "config": asdict(config), "path": str(out / "shards" / f"{t}_{i:04d}.npz")}
            for t in tasks for i in range(episodes)]
    results = map_jobs(_run, jobs, workers, "descents", progress)
    assemble(out)
    from policy.train.fine import FineCache
    from policy.model import actions
    cache = FineCache(out)
    names = actions()
    per_action = {names[a]: int(n) for a, n in zip(*np.unique(cache.arrays["action"], return_counts=True))}
    summary = {"config": asdict(config), "episodes_per_task": episodes, "samples": len(cache), "per_action": per_action,
               "dropped": [r for r in results if r["status"] == "dropped"]}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m policy.train.descents", epilog=1)
    ap.add_argument("--out", required=True, help="the fine cache to write (OUT/shards: resumed)")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per task")
    ap.add_argument("--tasks", default="all", help="all, or comma-separated task names")
    d = DescentConfig()
    ap.add_argument("--per-action", type=int, default=d.per_action, help="perturbed approaches before each action")
    ap.add_argument("--noise", type=float, default=d.noise, help="m per axis")
    ap.add_argument("--rotation-noise-deg", type=float, default=d.rotation_noise_deg)
    ap.add_argument("--seed", type=int, default=0, help="base seed of the episodes")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from sim.dataset import DatasetError
    from sim.tasks import task_names
    tasks = task_names() if args.tasks == "all" else [t.strip() for t in args.tasks.split(",") if t.strip()]
    try:
        unknown = [t for t in tasks if t not in task_names()]
        if unknown:
            raise ValueError(f"--tasks: unknown {', '.join(unknown)}; tasks: {', '.join(task_names())}")
        if args.episodes < 1 or args.workers < 1:
            raise ValueError("--episodes and --workers must be positive")
        config = DescentConfig(per_action=args.per_action, noise=args.noise,
                               rotation_noise_deg=args.rotation_noise_deg, seed=args.seed)
        summary = collect(args.out, tasks, args.episodes, config, args.workers, not args.no_progress)
    except (DatasetError, ValueError) as err:
        return fail(err)
    print(json.dumps({k: summary[k] for k in ("samples", "per_action")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
