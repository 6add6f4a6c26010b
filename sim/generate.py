"""python -m sim.generate: the demonstration dataset, resumable and parallel.

    python -m sim.generate --tasks all --episodes 100 --test-episodes 10 --out data/ --workers 2 --seed 0

Episode i of task t in split s (train / test) is a pure function of (task, seed) with the seed
derived from (S, s, t, i, attempt) by SHA-256 (`episode_seed`), written to
``OUT/<split>/<task>/<task>_<i:04d>.h5`` (`sim.dataset`, atomic). A failed attempt (IK infeasible,
no path, slipped, success check false, no plan, unsupported action) is retried with the next
attempt's seed, up to `--max-attempts`, and counted by cause; an episode whose every attempt
fails is dropped, never saved. An interrupted run resumes: finished files are skipped (their
header records the seed, attempt and earlier failures, so the manifest is rebuilt exactly),
leftover temporary files are removed. ``OUT/manifest.json`` (rewritten atomically after every
episode) records versions, the configuration, seeds, per-episode outcomes and counts by task
and cause.

Random compositions (`sim.tasks.random_composition`, the generator's current version) come from
`--compositions N` (train) and `--test-compositions M`: composition i of a split is drawn from the
seed of (S, split, "random-vV", i, attempt), the same seed that lays out its scene, so a failed
attempt draws another composition. They go to ``OUT/<split>/random-vV/random-vV_<i:04d>.h5`` in the
same schema, each file's task the composition's name (`random-vV-<seed>`, which rebuilds it):

    python -m sim.generate --episodes 0 --compositions 400 --test-compositions 40 --out data/compositions

Harder evaluation splits (unseen colours, more objects, jittered cameras) come from the same
command with `--colors heldout --extra-distractors 1 --camera-jitter 5` and another `--seed`:

    python -m sim.generate --tasks all --episodes 0 --test-episodes 10 --seed 1 \
        --colors heldout --extra-distractors 1 --camera-jitter 5 --out data/hard
"""
from __future__ import annotations

from common.cli import command_parser

from common.pool import PoolConfig, PoolError, add_pool_flags, pool_config, run_jobs
from common.report import fail

import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim.dataset import DatasetError, EpisodeFile, EpisodeRecord, Step, software_versions, write_episode
from sim.motion import FAILURE_CAUSES, MotionFailure

MANIFEST = "manifest.json"


@dataclass(frozen=True)
class GenerationConfig:
    """What determines an episode's content (besides task and seed)."""

    size: int = 128                     # camera resolution (square)
    cameras: tuple[str, ...] = ("front", "left_shoulder", "right_shoulder", "wrist")
    samples: int = 8                    # intermediate observations per keypoint (about 80 a demonstration, as the thesis)
    reference_size: int = 32            # canonical view size
    settle: float = 0.3                 # s of physics before the first observation
    max_attempts: int = 5
    # harder evaluation splits (the defaults change nothing):
    colors: str = "train"               # "heldout": only colours no training scene has (sim.scene.HELDOUT_COLORS)
    extra_distractors: int = 0          # > 0: this many distractors beyond any training scene's
    camera_jitter: float = 0.0          # degrees: every camera turned by this angle, a random direction per episode

    def __post_init__(self):
        from sim.cameras import DEFAULT_CAMERAS

        known = [c.name for c in DEFAULT_CAMERAS]
        for c in self.cameras:
            if c not in known:
                raise ValueError(f"cameras: unknown camera {c!r}; known: {', '.join(known)}")
        if self.size < 8 or self.samples < 0 or self.max_attempts < 1 or self.reference_size < 4:
            raise ValueError(f"invalid generation config {self}")
        if not 0.0 <= self.camera_jitter <= 45.0:
            raise ValueError(f"camera_jitter must be in [0, 45] degrees, got {self.camera_jitter}")
        self.variation()   # checks colors and extra_distractors

    def variation(self):
        from sim.tasks import SceneVariation
        return SceneVariation(self.colors, self.extra_distractors)


def episode_seed(base: int, split: str, task: str, index: int, attempt: int) -> int:
    """Deterministic 60-bit seed of one attempt at one episode (the dataset's range, `common.seeds`)."""
    digest = hashlib.sha256(f"{base}/{split}/{task}/{index}/{attempt}".encode()).hexdigest()
    return int(digest[:15], 16)


def dataset_seeds(episodes: int = 100, test_episodes: int = 10, attempts: int = 5, base: int = 0) -> set[int]:
    """Seeds the default dataset command can use (every task, split, index and attempt): what the
    benchmark and the closed-loop trials must never reuse."""
    from sim.tasks import task_names
    return {episode_seed(base, split, task, i, a) for task in task_names()
            for split, n in (("train", episodes), ("test", test_episodes)) for i in range(n) for a in range(attempts)}


@dataclass
class EpisodeStart:
    """What every episode starts from: the task, its scene for the seed with the config's cameras,
    settled, its objects, candidate atoms and a plan from the true symbolic state."""
    task: object
    scene: object
    world: object
    objects: dict[str, str]
    atoms: list
    plan: list


def start_episode(task_name: str, seed: int, config: GenerationConfig = GenerationConfig()) -> EpisodeStart:
    """The start of an episode (`make_episode`'s, and `policy.dagger`'s); MotionFailure (with a
    cause) when the scene cannot be built or planned."""
    from sim.cameras import DEFAULT_CAMERAS, CameraConfig
    from sim.predicates import all_ground_atoms
    from sim.tasks import TaskError, get_task, plan_for
    from sim.world import World, WorldConfig

    task = get_task(task_name)
    try:
        scene = task.scene(seed, config.variation())
    except TaskError as err:
        raise MotionFailure("error", str(err)) from None
    specs = tuple(c for c in DEFAULT_CAMERAS if c.name in config.cameras)
    if config.camera_jitter:
        rng = np.random.default_rng([seed, 41])
        specs = tuple(c.jittered(np.radians(config.camera_jitter), rng) for c in specs)
    cams = CameraConfig(width=config.size, height=config.size, cameras=specs)
    world = World(scene, WorldConfig(cameras=cams))
    world.step(config.settle)
    objects = task.objects(scene)
    atoms = all_ground_atoms(objects)
    try:
        plan = plan_for(task, scene, world.snapshot())
    except TaskError as err:
        raise MotionFailure("no_plan", str(err)) from None
    return EpisodeStart(task, scene, world, objects, atoms, plan)


def make_episode(task_name: str, seed: int, config: GenerationConfig = GenerationConfig()) -> EpisodeRecord:
    """Build the task's scene for `seed`, plan from its grounded state, run the expert, check success.
    MotionFailure (with a cause) when the episode fails."""
    from sim.expert import Expert, ExpertConfig
    from sim.references import canonical_views

    start = start_episode(task_name, seed, config)
    task, scene, world, objects, atoms, plan = (start.task, start.scene, start.world, start.objects, start.atoms,
                                                start.plan)
    trace = Expert(world, atoms, ExpertConfig(samples=config.samples), seed=seed).execute(plan)
    if not task.success(world):
        raise MotionFailure("success_false", f"{task_name}(seed={seed}): the goal does not hold after the plan")
    refs = canonical_views(scene, config.reference_size, seed)
    steps = [Step(obs, a, k, isk, state, poses, half) for obs, state, a, k, isk, poses, half in trace.steps]
    return EpisodeRecord(task_name, seed, objects, atoms, plan, trace.keypoints, trace.keypoint_actions,
                         {n: refs[n] for n in objects}, steps, scene=scene.to_dict())


@dataclass(frozen=True)
class Job:
    split: str
    task: str
    index: int
    base_seed: int
    path: str
    config: GenerationConfig
    version: int | None = None     # random compositions of this generator version (task: their family)


def attempt_task(job: Job, seed: int) -> str:
    """The task an attempt runs: the job's, or for random compositions the one drawn from the
    attempt's seed (`random-vV-<seed>`)."""
    from sim.tasks.random_compositions import task_name
    return job.task if job.version is None else task_name(seed, job.version)


def run_job(job: Job) -> dict:
    """Generate one episode (with retries) unless its file exists; returns its manifest entry."""
    path = Path(job.path)
    if path.is_file():
        try:
            with EpisodeFile(path) as ep:
                return {"status": "ok", "seed": ep.seed, "attempt": ep.attempt, "failures": ep.failures,
                        "steps": ep.num_steps, "file": path.name}
        except DatasetError:
            path.unlink()  # a damaged file is regenerated
    failures = []
    t0 = time.perf_counter()
    for attempt in range(job.config.max_attempts):
        seed = episode_seed(job.base_seed, job.split, job.task, job.index, attempt)
        try:
            record = make_episode(attempt_task(job, seed), seed, job.config)
        except MotionFailure as err:
            failures.append({"attempt": attempt, "seed": seed, "cause": err.cause, "message": str(err)[:300]})
            continue
        except Exception as err:  # a bug or a physics blow-up: counted, never saved
            failures.append({"attempt": attempt, "seed": seed, "cause": "error", "message": repr(err)[:300]})
            continue
        record.attempt, record.failures = attempt, failures
        write_episode(path, record)
        return {"status": "ok", "seed": seed, "attempt": attempt, "failures": failures, "steps": len(record.steps),
                "file": path.name, "seconds": round(time.perf_counter() - t0, 2)}
    return {"status": "dropped", "failures": failures, "seconds": round(time.perf_counter() - t0, 2)}


def _key(job: Job) -> str:
    return f"{job.split}/{job.task}/{job.index:04d}"


def summarise(entries: dict[str, dict]) -> dict:
    """Counts per split and task: episodes saved, dropped, observations, failures by cause."""
    counts: dict = {}
    for key, e in sorted(entries.items()):
        split, task, _ = key.split("/")
        c = counts.setdefault(split, {}).setdefault(task, {"ok": 0, "dropped": 0, "steps": 0, "attempts": 0,
                                                          "failures": {k: 0 for k in FAILURE_CAUSES}})
        c[e["status"]] += 1
        c["steps"] += e.get("steps", 0)
        c["attempts"] += len(e["failures"]) + (e["status"] == "ok")
        for f in e["failures"]:
            c["failures"][f["cause"]] += 1
    return counts


def write_manifest(out: Path, args: dict, config: GenerationConfig, entries: dict) -> None:
    from common.files import atomic_write_text

    manifest = {"format": "tampil-dataset-manifest", "software": software_versions(), "arguments": args,
                "config": asdict(config), "counts": summarise(entries), "episodes": dict(sorted(entries.items()))}
    atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True))


def read_manifest(out: Path) -> dict:
    path = out / MANIFEST
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: not valid JSON: {err}") from None


def generate(out: str | Path, tasks: list[str], episodes: int, test_episodes: int = 0, seed: int = 0,
             workers: int = 1, config: GenerationConfig = GenerationConfig(), progress: bool = True,
             compositions: int = 0, test_compositions: int = 0, pool: PoolConfig | None = None) -> dict:
    """Generate (or resume) a dataset (`compositions`, `test_compositions`: random compositions of
    the generator's current version per split; `pool`: where the episodes run, default a local
    pool of `workers`); returns the manifest's counts."""
    from sim.tasks import CURRENT_VERSION
    from sim.tasks.random_compositions import PREFIX
    pool = pool or PoolConfig(workers=workers)

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for tmp in out.rglob(".*.tmp"):  # temporaries of writes an interrupted run left behind
        tmp.unlink()
    old = read_manifest(out)
    if old and old.get("config") not in (None, json.loads(json.dumps(asdict(config)))):
        raise DatasetError(f"{out / MANIFEST}: generated with config {old['config']}, now {asdict(config)}: "
                           f"use another --out or the same options")
    # index-major: an interrupted run leaves every task (and both splits) about equally far along
    jobs = [Job(split, t, i, seed, str(out / split / t / f"{t}_{i:04d}.h5"), config)
            for i in range(max(episodes, test_episodes))
            for split, n in (("train", episodes), ("test", test_episodes)) if i < n for t in tasks]
    family = f"{PREFIX}-v{CURRENT_VERSION}"
    jobs += [Job(split, family, i, seed, str(out / split / family / f"{family}_{i:04d}.h5"), config, CURRENT_VERSION)
             for i in range(max(compositions, test_compositions))
             for split, n in (("train", compositions), ("test", test_compositions)) if i < n]
    entries = {k: v for k, v in old.get("episodes", {}).items() if v.get("status") == "dropped"}
    args = {"tasks": tasks, "episodes": episodes, "test_episodes": test_episodes, "seed": seed}
    if compositions or test_compositions:
        args.update(compositions=compositions, test_compositions=test_compositions, generator_version=CURRENT_VERSION)
    todo = [j for j in jobs if _key(j) not in entries]
    t0 = time.perf_counter()

    def status(_):
        return {"saved": sum(e["status"] == "ok" for e in entries.values()),
                "failed": sum(len(e["failures"]) for e in entries.values())}
    for key, entry in run_jobs(_run_keyed, todo, pool, "episodes", progress, done=len(jobs) - len(todo), status=status):
        entries[key] = entry
        write_manifest(out, args, config, entries)
    write_manifest(out, args, config, entries)
    counts = summarise(entries)
    counts["_wall_seconds"] = round(time.perf_counter() - t0, 1)
    return counts


def _run_keyed(job: Job) -> tuple[str, dict]:
    return _key(job), run_job(job)


def main(argv: list[str] | None = None) -> int:
    from sim.tasks import task_names

    ap = command_parser(__doc__, prog="python -m sim.generate")
    ap.add_argument("--tasks", default="all", help=f"comma-separated task names or 'all' ({', '.join(task_names())})")
    ap.add_argument("--episodes", type=int, default=100, help="training episodes per task (default 100)")
    ap.add_argument("--test-episodes", type=int, default=0, help="held-out episodes per task, own seeds (default 0)")
    ap.add_argument("--compositions", type=int, default=0, metavar="N",
                    help="training episodes of random compositions (default 0; sim.tasks.random_composition)")
    ap.add_argument("--test-compositions", type=int, default=0, metavar="M",
                    help="held-out episodes of random compositions (default 0)")
    ap.add_argument("--out", required=True, help="dataset directory (resumed when it exists)")
    add_pool_flags(ap, workers=1)
    ap.add_argument("--seed", type=int, default=0, help="base seed S (default 0)")
    ap.add_argument("--max-attempts", type=int, default=GenerationConfig.max_attempts,
                    help="attempts (fresh seeds) per episode before it is dropped")
    ap.add_argument("--size", type=int, default=GenerationConfig.size, help="camera resolution in pixels")
    ap.add_argument("--cameras", default=",".join(GenerationConfig.cameras), help="comma-separated camera names")
    ap.add_argument("--samples", type=int, default=GenerationConfig.samples,
                    help="intermediate observations per keypoint")
    hard = ap.add_argument_group("harder evaluation splits (defaults: the training distribution)")
    hard.add_argument("--colors", default="train", choices=("train", "heldout"),
                      help="heldout: only colours that training scenes never use")
    hard.add_argument("--extra-distractors", type=int, default=0, metavar="N",
                      help="N distractors beyond the most any training scene of the task has")
    hard.add_argument("--camera-jitter", type=float, default=0.0, metavar="DEG",
                      help="turn every camera by DEG degrees in a random direction (per episode)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    tasks = task_names() if args.tasks == "all" else [t.strip() for t in args.tasks.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in task_names()]
    if unknown:
        ap.error(f"--tasks: unknown task(s) {', '.join(unknown)}; known: {', '.join(task_names())}")
    if min(args.episodes, args.test_episodes, args.compositions, args.test_compositions) < 0 or args.workers < 1:
        ap.error("--episodes, --test-episodes, --compositions and --test-compositions must be >= 0, --workers >= 1")
    try:
        config = GenerationConfig(size=args.size, cameras=tuple(c for c in args.cameras.split(",") if c),
                                  samples=args.samples, max_attempts=args.max_attempts, colors=args.colors,
                                  extra_distractors=args.extra_distractors, camera_jitter=args.camera_jitter)
    except ValueError as err:
        ap.error(str(err))
    try:
        counts = generate(args.out, tasks, args.episodes, args.test_episodes, args.seed, args.workers, config,
                          progress=not args.no_progress, compositions=args.compositions,
                          test_compositions=args.test_compositions, pool=pool_config(args))
    except (DatasetError, PoolError) as err:
        return fail(err)
    wall = counts.pop("_wall_seconds")
    for split, per_task in counts.items():
        for task, c in per_task.items():
            causes = ", ".join(f"{k} {v}" for k, v in c["failures"].items() if v) or "none"
            print(f"{split}/{task}: {c['ok']} saved, {c['dropped']} dropped, {c['steps']} observations; "
                  f"failed attempts: {causes}")
    print(f"wall time {wall} s; manifest: {Path(args.out) / MANIFEST}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
