"""python -m policy.train.dagger: DAgger data: the policy acts, the expert says what it should have done.

    python -m policy.train.dagger policy/checkpoints/policy.safetensors --out data/dagger --episodes 20 \\
        [--tasks all] [--beta 0.0] [--workers 2] [--seed 0]

An episode (task, seed = `sim.generate.episode_seed(seed, "dagger", task, index, attempt)`, a
split of its own, so disjoint from the dataset's and the evaluations' seeds): the task's scene with
the dataset's cameras, a plan from its true symbolic state, then per action:

1. the expert's keypoints for the action from the live world (`sim.expert.GENERATORS`, the rest
   of the plan as context) are its labels;
2. the policy executes it as `policy.executor.PolicyExecutor` would (moves as the expert's, at
   most the expert's keypoint count); before each of its moves the observation is recorded with
   the expert's keypoint for that step. With probability `beta` a step takes the expert's
   keypoint instead (DAgger's mixture). When the policy says done before the expert would, the
   expert finishes the action (still recorded), so that no state is labelled both ways;
3. the action's PDDL effects must then hold in the simulator; the episode ends at the first
   action whose effects do not (`success` false: its last observation is then no done sample,
   see `policy.train.policy_samples`), where a move fails, or where the policy moved an object the
   action does not touch by more than `moved_tolerance` (the expert's labels assume it in place).

Episodes are `sim.dataset` files (schema 2, the dataset's cameras and sizes) under
OUT/train/<task>/, resumable (an existing file is kept): `grounding.data` caches them and
`policy.train --data DEMOS_CACHE,DAGGER_CACHE` learns from both.
"""
from __future__ import annotations

from common.cli import command_parser
from common.pool import add_pool_flags

from common.report import fail

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


SPLIT = "dagger"


@dataclass(frozen=True)
class DaggerConfig:
    beta: float = 0.0                 # probability that a step executes the expert's keypoint
    moved_tolerance: float = 0.02     # m: an object the action does not name may move this far
    done_threshold: float = 0.5
    seed: int = 0                     # base seed of the episodes

    def __post_init__(self):
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"--beta: a probability in [0, 1], got {self.beta}")
        if self.moved_tolerance <= 0 or not 0.0 < self.done_threshold < 1.0:
            raise ValueError("DaggerConfig: moved_tolerance > 0 and done_threshold in (0, 1)")


def episode(task_name: str, seed: int, policy, config: DaggerConfig = DaggerConfig()):
    """One DAgger episode: (sim.dataset.EpisodeRecord, summary dict). Raises sim.motion.MotionFailure
    when the scene cannot be built or planned (no observation recorded)."""
    from planner import load_domain
    from sim.dataset import EpisodeRecord, Step, software_versions
    from sim.expert import GENERATORS, Expert, Context
    from sim.generate import GenerationConfig, start_episode
    from sim.motion import MotionFailure
    from sim.predicates import state_vector, true_atoms
    from sim.references import canonical_views

    from policy.evaluate.trials import effects_gap
    from policy.executor import EXPERT_KEYPOINTS, linear_move

    gen = GenerationConfig()                          # the dataset's cameras, sizes and settling
    start = start_episode(task_name, seed, gen)
    scene, world, objects, atoms, plan = start.scene, start.world, start.objects, start.atoms, start.plan
    domain = load_domain("tabletop")
    refs = canonical_views(scene, gen.reference_size, seed)
    expert = Expert(world, atoms, seed=seed, record=False)
    rng = np.random.default_rng([seed, 17])
    names = [o.name for o in scene.objects]
    keypoints, keypoint_actions, steps = [], [], []
    summary = {"task": task_name, "seed": seed, "plan": [str(a) for a in plan], "actions": [], "end": "plan"}

    def record(action_index: int, keypoint_index: int) -> None:
        snap = world.snapshot()
        poses = np.stack([snap.objects[n].pose for n in names])
        half = np.stack([snap.objects[n].half_extents for n in names])
        steps.append(Step(world.observe(), action_index, keypoint_index, True,
                          state_vector(snap, candidates=atoms), poses, half))

    def positions() -> np.ndarray:
        snap = world.snapshot()
        return np.stack([snap.objects[n].pose[:3, 3] for n in names])

    for i, action in enumerate(plan):
        try:
            segments = GENERATORS[action.name](Context(expert, list(plan[i + 1:])), action.args)
        except MotionFailure as err:
            summary["end"] = f"expert_{err.cause}"
            break
        base = len(keypoints)
        keypoints += [s.keypoint for s in segments]
        keypoint_actions += [i] * len(segments)
        before, start = true_atoms(world.snapshot()), positions()
        others = [k for k, n in enumerate(names) if n not in action.args]
        taken = {"action": str(action), "policy_steps": 0, "expert_steps": 0}
        expert_takes_over = False
        failed = None
        for k, seg in enumerate(segments[:EXPERT_KEYPOINTS.get(action.name, len(segments))]):
            record(i, base + k)
            use_expert = expert_takes_over or rng.random() < config.beta
            if not use_expert:
                pred = policy.predict(steps[-1].observation, action, {a: refs[a] for a in action.args if a in refs}, k)
                if pred.done >= config.done_threshold:
                    expert_takes_over = use_expert = True         # too early: the expert finishes the action
            target = seg.keypoint if use_expert else pred.keypoint
            taken["expert_steps" if use_expert else "policy_steps"] += 1
            try:
                expert.motion.move_to_keypoint(target, linear_move(action.name, k))
            except MotionFailure as err:
                failed = f"move_{err.cause}"
                break
            if others and np.linalg.norm(positions()[others] - start[others], axis=1).max() > config.moved_tolerance:
                failed = "moved_other"
                break
        if failed is None:
            missing, unexpected = effects_gap(domain, objects, before, action, true_atoms(world.snapshot()))
            if missing or unexpected:
                failed = "effects"
        taken["result"] = failed or "ok"
        summary["actions"].append(taken)
        if failed:
            summary["end"] = failed
            break
    success = summary["end"] == "plan"
    if success:
        record(len(plan) - 1, len(keypoints) - 1)      # the arrival after the last action: its done sample
    rec = EpisodeRecord(task_name, seed, objects, atoms, plan, keypoints, keypoint_actions,
                        {n: refs[n] for n in objects}, steps, scene=scene.to_dict(), success=success,
                        software=software_versions())
    summary.update(steps=len(steps), success=success)
    return rec, summary


_POLICY = None


def _run(job: dict) -> dict:
    """One episode in a worker (skipped when its file exists); never raises."""
    global _POLICY
    from sim.dataset import write_episode
    from sim.generate import episode_seed
    from sim.motion import MotionFailure
    from policy.evaluate.trials import quiet_drake
    quiet_drake()
    path = Path(job["path"])
    if path.is_file():
        return {"file": str(path), "status": "exists"}
    if _POLICY is None:
        from policy import load_policy
        _POLICY = load_policy(job["checkpoint"])
    config = DaggerConfig(**job["config"])
    t0 = time.perf_counter()
    failures = []
    for attempt in range(5):
        seed = episode_seed(config.seed, SPLIT, job["task"], job["index"], attempt)
        try:
            rec, summary = episode(job["task"], seed, _POLICY, config)
        except MotionFailure as err:
            failures.append({"seed": seed, "cause": err.cause})
            continue
        if not rec.steps:
            failures.append({"seed": seed, "cause": summary["end"]})
            continue
        rec.attempt, rec.failures = attempt, failures
        write_episode(path, rec)
        return {"file": str(path), "status": "ok", **summary, "seconds": round(time.perf_counter() - t0, 2)}
    return {"file": str(path), "status": "dropped", "failures": failures}


def collect(checkpoint: str, out: str | Path, tasks: list[str], episodes: int, config: DaggerConfig = DaggerConfig(),
            workers: int = 1, progress: bool = True, pool=None) -> dict:
    """Collect `episodes` DAgger episodes of each task into OUT/train/<task>/ (resumable); writes
    OUT/summary.json (per task: episodes, their end causes, recorded observations, policy steps).
    `pool`: a `common.pool.PoolConfig` (default: a local pool of `workers`)."""
    from common.pool import map_jobs
    from common.files import atomic_write_text
    out = Path(out)
    jobs = [{"task": t, "index": i, "checkpoint": str(checkpoint), "config": asdict(config),
             "path": str(out / "train" / t / f"{SPLIT}_{i:04d}.h5")} for t in tasks for i in range(episodes)]
    results = map_jobs(_run, jobs, workers, "dagger", progress, config=pool)
    per_task: dict[str, dict] = {}
    for r in results:
        t = Path(r["file"]).parent.name
        e = per_task.setdefault(t, {"episodes": 0, "ends": {}, "observations": 0, "policy_steps": 0, "expert_steps": 0})
        if r["status"] != "ok":
            e["ends"][r["status"]] = e["ends"].get(r["status"], 0) + 1
            continue
        e["episodes"] += 1
        e["ends"][r["end"]] = e["ends"].get(r["end"], 0) + 1
        e["observations"] += r["steps"]
        e["policy_steps"] += sum(a["policy_steps"] for a in r["actions"])
        e["expert_steps"] += sum(a["expert_steps"] for a in r["actions"])
    summary = {"checkpoint": str(checkpoint), "config": asdict(config), "episodes_per_task": episodes, "tasks": per_task}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m policy.train.dagger", epilog=1)
    ap.add_argument("checkpoint", help="the policy that acts (policy.load_policy)")
    ap.add_argument("--out", required=True, help="where the episodes go (OUT/train/<task>/; resumed)")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per task")
    ap.add_argument("--tasks", default="all", help="all, or comma-separated task names")
    ap.add_argument("--beta", type=float, default=DaggerConfig.beta, help="probability of a step by the expert")
    ap.add_argument("--seed", type=int, default=0, help="base seed of the episodes")
    add_pool_flags(ap, workers=1)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from common.pool import PoolError, pool_config
    from sim.dataset import DatasetError
    from sim.tasks import task_names
    tasks = task_names() if args.tasks == "all" else [t.strip() for t in args.tasks.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in task_names()]
    try:
        if unknown:
            raise ValueError(f"--tasks: unknown {', '.join(unknown)}; tasks: {', '.join(task_names())}")
        if args.episodes < 1 or args.workers < 1:
            raise ValueError("--episodes and --workers must be positive")
        from policy import load_policy
        load_policy(args.checkpoint)                   # a bad checkpoint fails here, naming the file
        summary = collect(args.checkpoint, args.out, tasks, args.episodes,
                          DaggerConfig(beta=args.beta, seed=args.seed), args.workers, not args.no_progress,
                          pool_config(args))
    except (DatasetError, ValueError, PoolError) as err:
        return fail(err)
    print(json.dumps(summary["tasks"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
