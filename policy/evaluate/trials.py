"""One closed-loop trial of a keypoint policy on one symbolic action, and its seeds.

    python -m policy.evaluate policy/checkpoints/policy.safetensors --actions all --trials 20 --out out/policy-eval
    python -m policy.evaluate expert --actions pick,push --trials 5 --out out/expert-eval   # the sanity row

A trial of action A: take the next task whose plan uses A (round-robin over the tasks that use
it), build its scene for the trial's seed, let it settle, plan from the simulator's true symbolic
state, let the motion-planning expert execute the plan up to A's first occurrence (one action at
a time with the rest of the plan as context, as the loop's expert executor does), then let the
policy execute A alone with `policy.executor.PolicyExecutor` on the sealed world
(`sim.world.World.seal`: the prefix and the scorer read truth, the policy and its motion planner
only the cameras and the robot's own state; `perceive=False` plans around the simulator's objects
instead, a privileged comparison). Success: A's PDDL add and delete
effects hold in the simulator's symbolic state (`sim.predicates.true_atoms`) right afterwards,
the check the loop's monitor makes (whether the policy said done does not matter). A failure
before the policy acts (no scene, no plan, the plan lacks A, the expert's prefix failed or left
A inapplicable) is retried with the trial's next seed and counted apart, never as a policy
failure. CHECKPOINT `expert` is `policy.scripted.ExpertPolicy`: the expert's own keypoints
through the same executor (a sanity row near 100%).

Seeds: trial i's attempt k uses seed base + i + RETRY_STRIDE * k, the base one of
`common.seeds.TRIAL_RANGES` (fit, validation, test; RETRY_STRIDE 100,000, so at most 100,000
trials), ranges disjoint from the benchmark's (`common.seeds.CHAIN_RANGES`) and from the dataset's
(`sim.generate.episode_seed`: SHA-256-derived 60-bit seeds; checked at start against the
default dataset command's). Trials with the same index share the seed across actions, so two
actions of one task are measured on the same scenes.
"""
from __future__ import annotations

import json
import time
import traceback
from pathlib import Path

from common.seeds import BENCHMARK, RETRY_STRIDE, trial_seed

MAX_ATTEMPTS = 5
BENCHMARK_SEEDS = (BENCHMARK, BENCHMARK + RETRY_STRIDE)   # integration.benchmark's range
EXPERT = "expert"


ACTIONS = ("pick", "pick-from", "place", "put-on", "put-in", "lift", "push", "slide-on", "screw-in", "grasp",
           "turn-on", "open-drawer", "pour", "sweep")
"""The tabletop domain's actions (planner/domains/tabletop.pddl), in the thesis's order."""


class BadInput(ValueError):
    """An argument or checkpoint that cannot be used (exit 2); the message names it."""


class PrefixFailure(RuntimeError):
    """The trial could not reach the policy's action (not the policy's fault)."""

    def __init__(self, cause: str, message: str):
        super().__init__(message)
        self.cause = cause


def action_tasks(tasks: list[str]) -> dict[str, list[str]]:
    """Every action of ACTIONS -> the tasks (of `tasks`, in order) whose solution uses it (empty:
    not used). A task's solution is its plan from the nominal start (`Task.solution`; the eleven
    tasks' are fixed lists, a composition's is planned)."""
    from sim.tasks import get_task
    table: dict[str, list[str]] = {a: [] for a in ACTIONS}
    for name in tasks:
        task = get_task(name)
        for action in task.solution(task.scene(0)):
            users = table.setdefault(action.name, [])
            if name not in users:
                users.append(name)
    return table


def check_seeds(base: int, trials: int, attempts: int) -> None:
    if trials > RETRY_STRIDE:
        raise BadInput(f"--trials: at most {RETRY_STRIDE} (the seed range of one attempt), got {trials}")
    lo, hi = trial_seed(base, 0, 0), trial_seed(base, trials - 1, attempts - 1)
    if lo < 0 or (lo < BENCHMARK_SEEDS[1] and hi >= BENCHMARK_SEEDS[0]):
        raise BadInput(f"--seed-base {base}: the seeds {lo}..{hi} are negative or overlap the integration "
                       f"benchmark's ({BENCHMARK_SEEDS[0]:,} + episode)")
    from sim.generate import dataset_seeds
    clash = sorted(s for s in dataset_seeds() if lo <= s <= hi)
    if clash:
        raise BadInput(f"--seed-base {base}: seeds {clash[:3]} are the dataset's")


_POLICIES: dict[str, object] = {}   # one loaded checkpoint per process


def refinement(locator_refine, stand: float = 0.0) -> dict:
    """`load_policy`'s refinement arguments for a run's `locator_refine`: False/absent (none), True
    (every action: a run directory that kept no list) or the names of the actions refined; `stand`: its
    `RefineConfig.stand` (m; 0: standing types need not stand)."""
    if not locator_refine:
        return {"refine": None}
    from grounding.refine import RefineConfig
    return {"refine": RefineConfig(stand=stand), "refine_actions": None if locator_refine is True else tuple(locator_refine)}


def default_stand() -> float:
    """The policy's own `RefineConfig.stand` (`grounding.refine.RISE`)."""
    from grounding.refine import RISE
    return RISE


def load(checkpoint: str, fine: str | None = None, locator: str | None = None, locator_refine: bool | list = False,
         locator_stand: float | None = None):
    """The policy of a checkpoint file, with the fine stage of checkpoint `fine` and the arguments
    located by grounder `locator` when given (`locator_refine`: its positions refined, `grounding.refine`:
    True for every action, or the actions named; `locator_stand`: how high a standing kind's part must rise,
    None: the policy's default; cached per process); BadInput naming the file when it is missing or cannot be
    loaded."""
    stand = default_stand() if locator_stand is None else float(locator_stand)
    key = (checkpoint, fine, locator, locator_refine if isinstance(locator_refine, bool) else tuple(locator_refine),
           stand)
    if key in _POLICIES:
        return _POLICIES[key]
    if fine is not None and not Path(fine).is_file():
        raise BadInput(f"--fine {fine}: no such file (make one with python -m policy.train.fine train)")
    if locator is not None and not Path(locator).is_file():
        raise BadInput(f"--locator {locator}: no such file (a grounding checkpoint, python -m grounding.train)")
    path = Path(checkpoint)
    if not path.is_file():
        raise BadInput(f"checkpoint {checkpoint}: no such file (make one with python -m policy.train, "
                       f"or evaluate the expert with CHECKPOINT {EXPERT})")
    try:
        from policy import load_policy
    except ImportError as err:
        raise BadInput(f"checkpoint {checkpoint}: policy.load_policy is not available ({err})") from None
    try:
        policy = load_policy(path, fine=fine, locator=locator, **refinement(locator_refine, stand))
    except Exception as err:   # a corrupt or foreign file: whatever the loader raises, named
        raise BadInput(f"checkpoint {checkpoint}{f' with --fine {fine}' if fine else ''}"
                       f"{f' with --locator {locator}' if locator else ''}: cannot be loaded: "
                       f"{type(err).__name__}: {err}") from None
    _POLICIES[key] = policy
    return policy


def checkpoint_id(checkpoint: str) -> str:
    if checkpoint == EXPERT:
        return EXPERT
    from common.checkpoints import sha256_file
    return sha256_file(checkpoint)[:16]


def effects_gap(domain, objects, before, action, after) -> tuple[list[str], list[str]]:
    """(missing adds, present deletes) of `action` from `before` (atom sets) in `after`."""
    from planner.validator import apply_action
    b = frozenset((a.name, *a.args) for a in before)
    a = frozenset((x.name, *x.args) for x in after)
    expected = apply_action(domain, objects, b, action)
    fmt = lambda t: "(" + " ".join(t) + ")"
    return sorted(map(fmt, (expected - b) - a)), sorted(map(fmt, (b - expected) & a))


def camera_config(policy):
    """The dataset's cameras (`sim.generate.GenerationConfig`: 128 x 128), only those the policy's
    network reads (`policy.net.cameras`) when it says."""
    from sim.cameras import DEFAULT_CAMERAS, CameraConfig
    from sim.generate import GenerationConfig
    names = getattr(getattr(policy, "net", None), "cameras", None) or GenerationConfig.cameras
    size = GenerationConfig.size
    return CameraConfig(width=size, height=size, cameras=tuple(c for c in DEFAULT_CAMERAS if c.name in names))


def attempt(task_name: str, action_name: str, seed: int, checkpoint="expert", record: bool = False,
            executor: dict | None = None, fine: str | None = None, locator: str | None = None,
            locator_refine: bool | list = False, locator_stand: float | None = None,
            perceive: bool = True) -> tuple[dict, object]:
    """One attempt at a trial: (result, world). `checkpoint`: a file, `expert`, or a KeypointPolicy
    object (run on a sealed world, its motion planned around what the cameras see; `perceive`
    False: around the simulator's objects, on an open world, a privileged comparison); `executor`: `ExecutorConfig` fields (the defaults where absent); `fine`: a fine-stage
    checkpoint the policy refines its first keypoints with (`policy.fine`); `locator`: a grounding
    checkpoint that locates the action's arguments for the policy (`policy.learned`), its positions
    refined with `locator_refine` (`grounding.refine`: True every action's, or a list of those refined; `locator_stand`:
    `load`'s). PrefixFailure when the policy's action is not reached."""
    from planner import load_domain
    from planner.validator import NotApplicable, apply_action
    from policy.executor import ExecutorConfig, PolicyExecutor
    from sim.expert import Expert
    from sim.motion import MotionFailure
    from sim.predicates import true_atoms
    from sim.tasks import SETTLE, TaskError, get_task, plan_for
    from sim.obstacles import PerceptionConfig
    from sim.world import World, WorldConfig

    t0 = time.perf_counter()
    task = get_task(task_name)
    domain = load_domain("tabletop")
    try:
        scene = task.scene(seed)
    except TaskError as err:
        raise PrefixFailure("scene", str(err)) from None
    if isinstance(checkpoint, (str, Path)):
        policy = None if checkpoint == EXPERT else load(str(checkpoint), fine, locator, locator_refine, locator_stand)
    else:
        policy = checkpoint
    needs_obs = policy is not None and policy.needs_observation
    cameras = camera_config(policy) if needs_obs else None
    from sim.viewer import recording_meshcat
    meshcat = recording_meshcat() if record else None
    world = World(scene, WorldConfig(cameras=cameras), meshcat=meshcat)
    if record:
        from sim.viewer import start_recording
        meshcat.SetCameraPose([1.4, 0.9, 0.9], [0.45, 0.0, 0.05])
        start_recording(world)
    world.step(SETTLE)
    if policy is not None and perceive:
        world.seal()          # the learned policy runs on what a real robot has (sim.world.World.seal)
    objects = task.objects(scene)
    with world.privileged("prefix"):
        try:
            plan = plan_for(task, scene, world.snapshot())
        except TaskError as err:
            raise PrefixFailure("no_plan", str(err)) from None
        index = next((i for i, a in enumerate(plan) if a.name == action_name), None)
        if index is None:
            raise PrefixFailure("not_in_plan", f"{task_name}(seed={seed}): the plan {' '.join(map(str, plan))} "
                                               f"has no {action_name}")
        action, upcoming = plan[index], tuple(plan[index + 1:])
        expert = Expert(world, seed=seed, record=False)
        for i, a in enumerate(plan[:index]):
            before = true_atoms(world.snapshot())
            try:
                expert.execute([a], then=plan[i + 1:])
            except MotionFailure as err:
                raise PrefixFailure("expert_" + err.cause, f"expert prefix {a}: {err}") from None
            missing, unexpected = effects_gap(domain, objects, before, a, true_atoms(world.snapshot()))
            if missing or unexpected:
                raise PrefixFailure("expert_effects", f"expert prefix {a}: missing {missing}, unexpected {unexpected}")
        before = true_atoms(world.snapshot())
    try:
        apply_action(domain, objects, frozenset((x.name, *x.args) for x in before), action)
    except NotApplicable as err:
        raise PrefixFailure("not_applicable", f"{action} after the expert prefix: {err}") from None
    perception = PerceptionConfig() if perceive else None
    if policy is None:
        from policy.scripted import ExpertPolicy
        policy = ExpertPolicy(world, upcoming, seed=seed)
        references, perception = {}, None    # the privileged reference: the expert's own obstacles
    else:
        from sim.references import canonical_views
        references = dict(canonical_views(scene, seed=seed))
    monitor = None
    if locator is not None and policy.needs_observation:      # the grounder judges retry_actions' effects
        from policy.monitor import load_monitor
        monitor = load_monitor(locator)
    runner = PolicyExecutor(policy, ExecutorConfig(**(executor or {})), seed=seed, monitor=monitor,
                            perception=perception)
    t1 = time.perf_counter()
    try:
        outcome = runner.execute(world, action, upcoming, references)
        completed, cause, message, keypoints = outcome.completed, outcome.cause, outcome.message, outcome.keypoints
    except Exception as err:   # a crash of the policy or the executor is the policy's failure, with its trace
        completed, cause, message, keypoints = False, "error", f"{type(err).__name__}: {err}", None
        message += "\n" + traceback.format_exc()[-1500:]
    policy_seconds = time.perf_counter() - t1
    with world.privileged("scorer"):
        missing, unexpected = effects_gap(domain, objects, before, action, true_atoms(world.snapshot()))
    success = not missing and not unexpected
    if success:
        why = None
    elif not completed:
        why = cause
    else:
        why = "effects"     # the policy said done, but the effects do not hold
    result = {"status": "ok", "task": task_name, "seed": seed, "action": str(action), "prefix": [str(a) for a in plan[:index]],
              "success": success, "cause": why, "completed": completed, "outcome_cause": cause,
              "message": message, "keypoints": keypoints, "missing": missing, "unexpected": unexpected,
              "policy_seconds": round(policy_seconds, 3), "wall_seconds": round(time.perf_counter() - t0, 3),
              "sim_seconds": round(float(world.time), 3)}
    return result, world


def run_trial(job: dict) -> dict:
    """One trial (with retries of failed prefixes) in a worker; writes its file; never raises."""
    from common.files import atomic_write_text
    quiet_drake()
    t0 = time.perf_counter()
    failures = []
    result = None
    for k in range(job["max_attempts"]):
        seed = trial_seed(job["seed_base"], job["trial"], k)
        rec = job["recordings"]
        want = rec is not None and not (Path(rec, "success.html").is_file() and Path(rec, "failure.html").is_file())
        try:
            result, world = attempt(job["task"], job["action"], seed, job["checkpoint"], record=want,
                                    executor=job.get("executor"), fine=job.get("fine"), locator=job.get("locator"),
                                    locator_refine=job.get("locator_refine", False),
                                    locator_stand=job.get("locator_stand"), perceive=job.get("perceive", True))
        except PrefixFailure as err:
            failures.append({"attempt": k, "seed": seed, "cause": err.cause, "message": str(err)[:400]})
            continue
        except BadInput as err:
            result = {"status": "error", "success": False, "cause": "bad_input", "message": str(err)}
            break
        except Exception as err:   # a crash in the scene or the expert's prefix: counted apart, retried
            failures.append({"attempt": k, "seed": seed, "cause": "error",
                             "message": f"{type(err).__name__}: {err}\n{traceback.format_exc()[-1200:]}"})
            continue
        result["attempt"] = k
        if want:
            path = Path(rec, "success.html" if result["success"] else "failure.html")
            if not path.is_file():
                from sim.viewer import save_recording
                try:
                    save_recording(world, path)
                    result["recording"] = str(path)
                except Exception as err:   # a recording is a by-product: never the trial's failure
                    result["recording_error"] = f"{type(err).__name__}: {err}"
        break
    if result is None:
        result = {"status": "prefix_failed", "success": None, "cause": "prefix_failed",
                  "message": f"no attempt of {job['max_attempts']} reached the policy's action"}
    result.update(action_name=job["action"], trial=job["trial"], task=result.get("task", job["task"]),
                  prefix_failures=failures, trial_wall_seconds=round(time.perf_counter() - t0, 3))
    result.setdefault("seed", trial_seed(job["seed_base"], job["trial"], 0))
    if result["status"] != "error":   # an unusable checkpoint in a worker: nothing saved, a rerun tries again
        atomic_write_text(Path(job["path"]), json.dumps(result, indent=1, default=float))
    return result


def quiet_drake() -> None:
    import logging
    logging.getLogger("drake").setLevel(logging.WARNING)
