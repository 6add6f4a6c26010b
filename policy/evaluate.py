"""python -m policy.evaluate: closed-loop success of a keypoint policy, per symbolic action.

    python -m policy.evaluate policy/checkpoints/policy.safetensors --actions all --trials 20 --out out/policy-eval
    python -m policy.evaluate expert --actions pick,push --trials 5 --out out/expert-eval   # the sanity row

A trial of action A: take the next task whose plan uses A (round-robin over the tasks that use
it), build its scene for the trial's seed, let it settle, plan from the simulator's true symbolic
state, let the motion-planning expert execute the plan up to A's first occurrence (one action at
a time with the rest of the plan as context, as the loop's expert executor does), then let the
policy execute A alone with `policy.executor.PolicyExecutor`. Success: A's PDDL add and delete
effects hold in the simulator's symbolic state (`sim.predicates.true_atoms`) right afterwards,
the check the loop's monitor makes (whether the policy said done does not matter). A failure
before the policy acts (no scene, no plan, the plan lacks A, the expert's prefix failed or left
A inapplicable) is retried with the trial's next seed and counted apart, never as a policy
failure. CHECKPOINT `expert` is `policy.scripted.ExpertPolicy`: the expert's own keypoints
through the same executor (a sanity row near 100%).

Seeds: trial i's attempt k uses seed SEED_BASE + i + RETRY_STRIDE * k (`--seed-base`, default
3,000,000; RETRY_STRIDE 100,000, so at most 100,000 trials), a range disjoint from the
benchmark's (`integration.benchmark`: 2,000,000 + episode) and from the dataset's
(`sim.generate.episode_seed`: SHA-256-derived 60-bit seeds; checked at start against the
default dataset command's). Trials with the same index share the seed across actions, so two
actions of one task are measured on the same scenes.

Output in OUT: `trials/<action>/<i>.json` (one per trial, written atomically when it ends; a
rerun skips the trials present, and refuses an OUT made with another checkpoint, seed base or
task set), `results.json` (also `--json FILE`), `results.md` (beside the thesis's table 5.7),
`success.png`, and `recordings/<action>/{success,failure}.html` (Meshcat, the first of each per
action; `--no-record` turns them off).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import sys
import time
import traceback
from pathlib import Path

from sim.stats import wilson

SEED_BASE = 3_000_000
RETRY_STRIDE = 100_000
MAX_ATTEMPTS = 5
BENCHMARK_SEEDS = (2_000_000, 2_000_000 + RETRY_STRIDE)   # integration.benchmark's SEED_BASE + episode
TARGET = 0.90
EXPERT = "expert"

ACTIONS = ("pick", "pick-from", "place", "put-on", "put-in", "lift", "push", "slide-on", "screw-in", "grasp",
           "turn-on", "open-drawer", "pour", "sweep")
"""The tabletop domain's actions (planner/domains/tabletop.pddl), in the thesis's order."""

THESIS = {"push": (5, 10), "slide-on": (6, 10), "pick": (1, 10), "put-in": (0, 10), "pour": (0, 10)}
"""Thesis table 5.7: closed-loop successes out of 10 of its learned policy; the other actions were
reported at no more than 4/10 each, without a number."""

CONFIG_FILE = "config.json"
DATASET_FILE = "dataset.json"


class BadInput(ValueError):
    """An argument or checkpoint that cannot be used (exit 2); the message names it."""


class PrefixFailure(RuntimeError):
    """The trial could not reach the policy's action (not the policy's fault)."""

    def __init__(self, cause: str, message: str):
        super().__init__(message)
        self.cause = cause


# ----------------------------------------------------------------------------------------------
# Which tasks use which action; seeds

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


def trial_seed(base: int, trial: int, attempt: int) -> int:
    return base + trial + RETRY_STRIDE * attempt


def dataset_seeds(episodes: int = 100, test_episodes: int = 10, attempts: int = 5, base: int = 0) -> set[int]:
    """Seeds the default dataset command can use (every task, split, index and attempt)."""
    from sim.generate import episode_seed
    from sim.tasks import task_names
    return {episode_seed(base, split, task, i, a) for task in task_names()
            for split, n in (("train", episodes), ("test", test_episodes)) for i in range(n) for a in range(attempts)}


def check_seeds(base: int, trials: int, attempts: int) -> None:
    if trials > RETRY_STRIDE:
        raise BadInput(f"--trials: at most {RETRY_STRIDE} (the seed range of one attempt), got {trials}")
    lo, hi = trial_seed(base, 0, 0), trial_seed(base, trials - 1, attempts - 1)
    if lo < 0 or (lo < BENCHMARK_SEEDS[1] and hi >= BENCHMARK_SEEDS[0]):
        raise BadInput(f"--seed-base {base}: the seeds {lo}..{hi} are negative or overlap the integration "
                       f"benchmark's ({BENCHMARK_SEEDS[0]:,} + episode)")
    clash = sorted(s for s in dataset_seeds() if lo <= s <= hi)
    if clash:
        raise BadInput(f"--seed-base {base}: seeds {clash[:3]} are the dataset's")


# ----------------------------------------------------------------------------------------------
# The policy

_POLICIES: dict[str, object] = {}   # one loaded checkpoint per process


def refinement(locator_refine, stand: float = 0.0) -> dict:
    """`load_policy`'s refinement arguments for a run's `locator_refine`: False/absent (none), True
    (every action, runs before session 25) or the names of the actions refined; `stand`: its
    `RefineConfig.stand` (m; 0: standing kinds need not stand, as before session 27)."""
    if not locator_refine:
        return {"refine": None}
    from grounding.refine import RefineConfig
    return {"refine": RefineConfig(stand=stand), "refine_actions": None if locator_refine is True else tuple(locator_refine)}


def default_stand() -> float:
    """The policy's own `RefineConfig.stand` (`policy.learned.STAND`)."""
    from policy.learned import STAND
    return STAND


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
        raise BadInput(f"--fine {fine}: no such file (make one with python -m policy.fine train)")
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
    h = hashlib.sha256()
    with open(checkpoint, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------------------------
# One trial

def effects_gap(domain, objects, before, action, after) -> tuple[list[str], list[str]]:
    """(missing adds, present deletes) of `action` from `before` (atom sets) in `after`."""
    from planner.validator import apply_action
    b = frozenset((a.name, *a.args) for a in before)
    a = frozenset((x.name, *x.args) for x in after)
    expected = apply_action(domain, objects, b, action)
    fmt = lambda t: "(" + " ".join(t) + ")"
    return sorted(map(fmt, (expected - b) - a)), sorted(map(fmt, (b - expected) & a))


_MESHCAT = None


def _meshcat():
    global _MESHCAT
    if _MESHCAT is None:
        from pydrake.geometry import Meshcat, MeshcatParams
        _MESHCAT = Meshcat(MeshcatParams())
    _MESHCAT.Delete()
    return _MESHCAT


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
            locator_refine: bool | list = False, locator_stand: float | None = None) -> tuple[dict, object]:
    """One attempt at a trial: (result, world). `checkpoint`: a file, `expert`, or a KeypointPolicy
    object; `executor`: `ExecutorConfig` fields (the defaults where absent); `fine`: a fine-stage
    checkpoint the policy refines its first keypoints with (`policy.fine`); `locator`: a grounding
    checkpoint that locates the action's arguments for the policy (`policy.learned`), its positions
    refined with `locator_refine` (`grounding.refine`: True every action's, or a list of those refined; `locator_stand`:
    `load`'s). PrefixFailure when the policy's action is not reached."""
    from planner import load_domain
    from planner.validator import NotApplicable, apply_action
    from sim.expert import Expert
    from sim.motion import MotionFailure
    from sim.predicates import true_atoms
    from sim.tasks import SETTLE, TaskError, get_task, plan_for
    from sim.world import World, WorldConfig

    from policy.executor import ExecutorConfig, PolicyExecutor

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
    meshcat = _meshcat() if record else None
    world = World(scene, WorldConfig(cameras=cameras), meshcat=meshcat)
    if record:
        from sim.viewer import start_recording
        meshcat.SetCameraPose([1.4, 0.9, 0.9], [0.45, 0.0, 0.05])
        start_recording(world)
    world.step(SETTLE)
    objects = task.objects(scene)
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
    if policy is None:
        from policy.scripted import ExpertPolicy
        policy = ExpertPolicy(world, upcoming, seed=seed)
        references = {}
    else:
        from sim.references import canonical_views
        references = dict(canonical_views(scene, seed=seed))
    monitor = None
    if locator is not None and policy.needs_observation:      # the grounder judges retry_actions' effects
        from policy.monitor import load_monitor
        monitor = load_monitor(locator)
    runner = PolicyExecutor(policy, ExecutorConfig(**(executor or {})), seed=seed, monitor=monitor)
    t1 = time.perf_counter()
    try:
        outcome = runner.execute(world, action, upcoming, references)
        completed, cause, message, keypoints = outcome.completed, outcome.cause, outcome.message, outcome.keypoints
    except Exception as err:   # a crash of the policy or the executor is the policy's failure, with its trace
        completed, cause, message, keypoints = False, "error", f"{type(err).__name__}: {err}", None
        message += "\n" + traceback.format_exc()[-1500:]
    policy_seconds = time.perf_counter() - t1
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
    from sim.scene import atomic_write_text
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
                                    locator_stand=job.get("locator_stand"))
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


# ----------------------------------------------------------------------------------------------
# Report

def load_trials(out: Path) -> dict[str, list[dict]]:
    """action -> its trial results (by trial index), from OUT/trials."""
    found: dict[str, list[dict]] = {}
    for path in sorted((out / "trials").glob("*/*.json")):
        try:
            r = json.loads(path.read_text())
        except (json.JSONDecodeError, OSError):
            continue
        found.setdefault(path.parent.name, []).append(r)
    for trials in found.values():
        trials.sort(key=lambda r: r.get("trial", 0))
    return found


def summarise(trials: list[dict]) -> dict:
    done = [t for t in trials if t.get("status") == "ok"]
    n, k = len(done), sum(bool(t["success"]) for t in done)
    causes: dict[str, int] = {}
    for t in done:
        if not t["success"]:
            causes[t.get("cause") or "unknown"] = causes.get(t.get("cause") or "unknown", 0) + 1
    prefix: dict[str, int] = {}
    for t in trials:
        for f in t.get("prefix_failures", []):
            prefix[f["cause"]] = prefix.get(f["cause"], 0) + 1
    secs = [t["trial_wall_seconds"] for t in trials if "trial_wall_seconds" in t]
    per_task: dict[str, list[int]] = {}
    for t in done:
        per_task.setdefault(t["task"], [0, 0])
        per_task[t["task"]][0] += bool(t["success"])
        per_task[t["task"]][1] += 1
    return {"trials": n, "successes": k, "rate": k / n if n else None, "wilson95": list(wilson(k, n)),
            "failures": dict(sorted(causes.items(), key=lambda kv: -kv[1])), "prefix_failures": prefix,
            "prefix_failed_trials": sum(t.get("status") == "prefix_failed" for t in trials),
            "errors": sum(t.get("status") == "error" for t in trials),
            "keypoints_mean": (sum(t["keypoints"] or 0 for t in done) / n) if n else None,
            "wall_seconds_mean": sum(secs) / len(secs) if secs else None,
            "policy_seconds_mean": (sum(t["policy_seconds"] for t in done) / n) if n else None,
            "per_task": per_task}


def thesis_cell(action: str) -> str:
    if action in THESIS:
        k, n = THESIS[action]
        return f"{k}/{n}"
    return "≤4/10¹"


def report(out: Path, config: dict, command: str, json_path: Path | None = None,
           dataset: dict | None = None) -> dict:
    """Rebuild results.json, results.md and success.png from the trial files present."""
    from sim.scene import atomic_write_text
    trials = load_trials(out)
    table = config["action_tasks"]
    per_action = {a: summarise(trials.get(a, [])) for a in ACTIONS if table.get(a) or trials.get(a)}
    success = {a: s["rate"] for a, s in per_action.items() if s["rate"] is not None}
    rates = list(success.values())
    recordings = {a: {kind: str(Path("recordings", a, f"{kind}.html"))
                      for kind in ("success", "failure") if (out / "recordings" / a / f"{kind}.html").is_file()}
                  for a in ACTIONS}
    results = {"success": success, "mean_success": sum(rates) / len(rates) if rates else None,
               "checkpoint": config["checkpoint"], "checkpoint_sha256_16": config["checkpoint_id"],
               "command": command, "seed_base": config["seed_base"], "executor": executor_options(config),
               "fine": config.get("fine"), "locator": config.get("locator"),
               "locator_refine": config.get("locator_refine", False),
               "locator_stand": config.get("locator_stand", 0.0), "target": TARGET,
               "not_used": [a for a in ACTIONS if not table.get(a)], "action_tasks": table,
               "per_action": per_action, "thesis_table_5_7": {a: thesis_cell(a).rstrip("¹") for a in ACTIONS},
               "recordings": {a: r for a, r in recordings.items() if r},
               "trials": [t for a in ACTIONS for t in trials.get(a, [])]}
    saved = out / DATASET_FILE    # the last --data run's metrics stay in the report of later runs
    if dataset is not None:
        atomic_write_text(saved, json.dumps(dataset, indent=1, default=float))
    elif saved.is_file():
        dataset = json.loads(saved.read_text())
    if dataset is not None:
        results["dataset"] = dataset
    text = json.dumps(results, indent=1, default=float)
    atomic_write_text(out / "results.json", text)
    if json_path is not None:
        atomic_write_text(Path(json_path), text)
    atomic_write_text(out / "results.md", markdown(results))
    plot(results, out / "success.png")
    return results


def markdown(results: dict) -> str:
    per, table = results["per_action"], results["action_tasks"]
    lines = ["# Closed-loop success per action", "",
             f"`{results['command']}`", "",
             f"Checkpoint `{results['checkpoint']}` (sha256 {results['checkpoint_sha256_16']}). A trial: the "
             "expert executes the task's plan up to the action's first occurrence, then the policy executes "
             "the action through `PolicyExecutor`; success = the action's PDDL add and delete effects hold in "
             "the simulator's symbolic state afterwards. Tasks are taken round-robin; seeds "
             f"{results['seed_base']} + trial (+ 100,000 per retry of a failed expert prefix, counted apart). "
             + executor_text(results)
             + f"Target: {TARGET:.0%}. Interval: 95% Wilson.", "",
             "| action | tasks | successes / trials | rate | 95% interval | main failure causes | expert-prefix "
             "retries | thesis (table 5.7) |",
             "|---|---|---|---|---|---|---|---|"]
    for a in ACTIONS:
        if not table.get(a) and a not in per:
            lines.append(f"| {a} | not used | - | - | - | - | - | {thesis_cell(a)} |")
            continue
        s = per[a]
        tasks = ", ".join(table.get(a, [])) or "not used"
        if s["trials"] == 0:
            ran = s["prefix_failed_trials"] or s["errors"]
            lines.append(f"| {a} | {tasks} | {'0 / 0' if ran else 'not run'} | - | - | - | {_prefix(s)} | "
                         f"{thesis_cell(a)} |")
            continue
        fails = ", ".join(f"{c}: {n}" for c, n in list(s["failures"].items())[:3]) or "-"
        lo, hi = s["wilson95"]
        lines.append(f"| {a} | {tasks} | {s['successes']} / {s['trials']} | {s['rate']:.0%} | {lo:.0%}-{hi:.0%} | "
                     f"{fails} | {_prefix(s)} | {thesis_cell(a)} |")
    mean = results["mean_success"]
    lines += ["", f"Mean over actions: {'-' if mean is None else f'{mean:.1%}'}"
              f"{'' if not results['not_used'] else '; not used by the tasks: ' + ', '.join(results['not_used'])}.",
              "", "¹ The thesis's table 5.7 reports closed-loop successes out of 10 for push (5), slide-on (6), "
              "pick (1), put-in (0) and pour (0); it gives no number for the other actions, only that each "
              "reached at most 4/10.", ""]
    if results.get("recordings"):
        lines += ["## Recordings (Meshcat HTML)", ""]
        for a, r in results["recordings"].items():
            lines.append(f"- {a}: " + ", ".join(f"[{k}]({p})" for k, p in r.items()))
        lines.append("")
    d = results.get("dataset")
    if d is not None:
        lines += ["## Dataset metrics (thesis table 5.7)", ""]
        if isinstance(d, str):
            lines += [d, ""]
        else:
            lines += ["| action | loss | keypoint loss | n | median error at keypoints: translation (cm) | "
                      "of it vertical (cm) | rotation (deg) | first keypoint: translation (cm) | rotation (deg) |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for a in ACTIONS:
                if a in d:
                    m = d[a]
                    errs = " | ".join(f"{m[k]:.2f}" if k in m else "-" for k in (
                        "translation_cm", "height_cm", "rotation_deg", "first_translation_cm", "first_rotation_deg"))
                    lines.append(f"| {a} | {m['loss']:.4f} | {m['loss_keypoints']:.4f} | {m['n']} | {errs} |")
            lines.append("")
    lines += ["## Per task", "", "| action | task | successes / trials |", "|---|---|---|"]
    for a, s in per.items():
        for t, (k, n) in s["per_task"].items():
            lines.append(f"| {a} | {t} | {k} / {n} |")
    return "\n".join(lines) + "\n"


def _prefix(s: dict) -> str:
    n = sum(s["prefix_failures"].values())
    text = "-" if not n else f"{n} ({', '.join(f'{c}: {k}' for c, k in s['prefix_failures'].items())})"
    if s["prefix_failed_trials"]:
        text += f"; {s['prefix_failed_trials']} trial(s) never reached the action"
    return text


def plot(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sim.figures import save_figure
    per = results["per_action"]
    actions = [a for a in ACTIONS if a in per]
    fig, ax = plt.subplots(figsize=(max(7.0, 0.6 * len(actions) + 4), 4.2))
    xs = range(len(actions))
    rates = [per[a]["rate"] or 0.0 for a in actions]
    lo = [max(0.0, r - per[a]["wilson95"][0]) if per[a]["trials"] else 0.0 for r, a in zip(rates, actions)]
    hi = [max(0.0, per[a]["wilson95"][1] - r) if per[a]["trials"] else 0.0 for r, a in zip(rates, actions)]
    ax.bar(xs, rates, 0.6, yerr=[lo, hi], capsize=2, color="tab:blue", label="this policy (95% Wilson)")
    tx = [i for i, a in enumerate(actions) if a in THESIS]
    ax.scatter(tx, [THESIS[actions[i]][0] / THESIS[actions[i]][1] for i in tx], marker="_", s=300, color="tab:red",
               zorder=3, label="thesis table 5.7")
    ax.axhline(TARGET, color="gray", lw=0.8, ls="--", label=f"target {TARGET:.0%}")
    for i, a in enumerate(actions):
        ax.text(i, 1.02, f"{per[a]['successes']}/{per[a]['trials']}", ha="center", fontsize=7)
    ax.set_xticks(list(xs))
    ax.set_xticklabels(actions, rotation=45, ha="right", fontsize=8)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("closed-loop success")
    ax.set_title(f"{Path(str(results['checkpoint'])).name}: success per action", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    save_figure(fig, path)


# ----------------------------------------------------------------------------------------------
# Dataset metrics

def dataset_metrics(checkpoint: str, cache: str) -> dict | str:
    """{action: {loss, loss_keypoints, n, median keypoint errors}} on a test cache (`policy.train.dataset_losses`), or
    the reason there are none."""
    if checkpoint == EXPERT:
        return "The expert has no network: no dataset metrics (--data is ignored for CHECKPOINT expert)."
    if not Path(cache).exists():
        raise BadInput(f"--data {cache}: no such cache")
    policy = load(checkpoint)
    try:
        from policy.train import dataset_losses
    except ImportError as err:
        raise BadInput(f"--data: policy.train.dataset_losses is not available ({err})") from None
    from sim.dataset import DatasetError
    net = getattr(policy, "net", None) or getattr(policy, "model", None) or policy
    try:
        return dataset_losses(net, cache)
    except (DatasetError, OSError, ValueError, KeyError) as err:   # a cache that does not fit the network
        raise BadInput(f"--data {cache}: {type(err).__name__}: {err}") from None


# ----------------------------------------------------------------------------------------------
# CLI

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


def executor_options(config: dict) -> dict:
    """The `ExecutorConfig` fields a run set (older runs kept them as refine/relax/turn_first keys)."""
    if "executor" in config:
        return dict(config["executor"])
    old = {"refine": config.get("refine", 0), "relax": config.get("relax", 0),
           "turn_first_deg": config.get("turn_first", 0.0)}
    return {k: v for k, v in old.items() if v}


def executor_text(results: dict) -> str:
    """The report's sentences on the executor's options and the fine stage."""
    from policy.executor import ExecutorConfig
    ex = executor_options(results)
    full = ExecutorConfig(**ex)
    text = ""
    if full.refine:
        which = "every action's" if full.refine_actions is None else "each " + ", ".join(full.refine_actions) + "'s"
        text += (f"On the way to {which} keypoints at least 5 cm away the executor looked again up to {full.refine} "
                 "time(s) (`ExecutorConfig.refine`, `refine_actions`). ")
    if ex.get("relax"):
        text += f"An unreachable rotation was tried turned part of the way, up to {ex['relax']} time(s) (`ExecutorConfig.relax`). "
    if ex.get("turn_first_deg"):
        text += (f"An open hand turned in place before a straight move turning it more than {ex['turn_first_deg']:g} "
                 "degrees (`ExecutorConfig.turn_first_deg`). ")
    if full.grip_in_place:
        text += ("A predicted gripper change happened where the hand was, only the fingers moving "
                 "(`ExecutorConfig.grip_in_place`). ")
    else:
        text += "Gripper changes moved to the predicted pose first (`grip_in_place` off). "
    if full.one_change:
        text += ("After its first keypoint an action changed the gripper at most once; a later predicted change was "
                 "not made (`ExecutorConfig.one_change`). ")
    if full.square_push:
        text += ("An empty fist's level push turned its fingers across the push first, where it was "
                 "(`ExecutorConfig.square_push`). ")
    if full.regrasp:
        text += (f"A grasp gone wrong (the hand stopped short of its descent, or closed on nothing: its own joint "
                 f"state) was undone and the action started over, up to {full.regrasp} time(s) (`ExecutorConfig.regrasp`). ")
    if full.retries and results.get("locator"):
        which = "every action" if full.retry_actions is None else ", ".join(full.retry_actions) or "no action"
        text += (f"When the policy said {which} was done, the grounder `{results['locator']}` judged on the cameras' "
                 "images whether its add effects held; where they did not, it was started over within its keypoint "
                 f"budget, up to {full.retries} time(s) (`ExecutorConfig.retries`, `retry_actions`, `policy.monitor`). ")
    if results.get("locator"):
        refined = results.get("locator_refine")
        text += (f"The action's arguments were located by the grounder `{results['locator']}` (its own positions in "
                 "place of the policy encoder's: anchors and pair geometry, `policy.learned`)")
        if refined:
            text += ", refined from the full-resolution frames (`grounding.refine`)"
            text += "" if refined is True else " for " + ", ".join(refined)
            if results.get("locator_stand"):
                text += (f", an argument of a kind that stands sought where its part rises {results['locator_stand']:g} m "
                         "above the table (`RefineConfig.stand`)")
        text += ". "
    if results.get("fine"):
        text += (f"First keypoints (with a two-step stage, also those after the approach) were refined by the fine "
                 f"stage `{results['fine']}` (`policy.fine`, its card says which actions). ")
    return text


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


def prepare(out: Path, checkpoint: str, seed_base: int, tasks: list[str], max_attempts: int,
            executor: dict | None = None, fine: str | None = None, locator: str | None = None,
            locator_refine: bool | list = False, locator_stand: float = 0.0) -> dict:
    """OUT's configuration (`write_config` writes it; a rerun must match it). `executor`: the
    `ExecutorConfig` fields set (defaults left out); `fine`: a fine-stage checkpoint or None;
    `locator`: a grounding checkpoint locating the arguments, or None; `locator_refine`: its positions refined
    (True: every action's; a list: those actions'; False: none); `locator_stand`: with them, how high a standing
    kind's part must rise (kept where > 0: runs before session 27 had none)."""
    from dataclasses import asdict

    from policy.executor import ExecutorConfig
    executor = dict(executor or {})
    try:
        full = json.loads(json.dumps(asdict(ExecutorConfig(**executor))))     # tuples as JSON lists
    except (TypeError, ValueError) as err:
        raise BadInput(f"executor options: {err}") from None
    config = {"checkpoint": checkpoint, "checkpoint_id": checkpoint_id(checkpoint), "seed_base": seed_base,
              "tasks": tasks, "max_attempts": max_attempts, "executor": executor, "executor_all": full, "fine": fine,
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
    from sim.scene import atomic_write_text
    atomic_write_text(out / CONFIG_FILE, json.dumps(config, indent=1))


def executor_actions(ap: argparse.ArgumentParser, field: str, what: str) -> None:
    """A --FIELD flag (dashes for underscores) naming the actions of an `ExecutorConfig` action list."""
    from policy.executor import ExecutorConfig
    default = ",".join(getattr(ExecutorConfig, field))
    ap.add_argument("--" + field.replace("_", "-"), default=default, metavar="A,B|all|none",
                    help=f"{what} (ExecutorConfig.{field}, default {default}; all: every action; none: no action)")


def main(argv: list[str] | None = None) -> int:
    from policy.executor import ExecutorConfig
    ap = argparse.ArgumentParser(prog="python -m policy.evaluate", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 2)[2])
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
    ap.add_argument("--seed-base", type=int, default=SEED_BASE, help=f"first trial seed (default {SEED_BASE:,})")
    ap.add_argument("--max-attempts", type=int, default=MAX_ATTEMPTS,
                    help=f"seeds tried per trial when the expert's prefix fails (default {MAX_ATTEMPTS})")
    ap.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    ap.add_argument("--refine", type=int, default=ExecutorConfig.refine, metavar="N",
                    help="the executor looks again up to N times on the way to each far keypoint of the --refine-actions "
                         f"(ExecutorConfig.refine, default {ExecutorConfig.refine}; 0: never)")
    executor_actions(ap, "refine_actions", "the actions that look again")
    ap.add_argument("--relax", type=int, default=0, metavar="N",
                    help="an unreachable rotation is tried turned part of the way, up to N times (ExecutorConfig.relax)")
    ap.add_argument("--turn-first", type=float, default=0.0, metavar="DEG",
                    help="an open hand turns in place before a straight move turning it more than DEG "
                         "(ExecutorConfig.turn_first_deg; 0: off)")
    ap.add_argument("--no-grip-in-place", dest="grip_in_place", action="store_false",
                    help="move to the predicted pose of a gripper change (default: it happens where the hand is, "
                         "ExecutorConfig.grip_in_place)")
    ap.add_argument("--no-one-change", dest="one_change", action="store_false",
                    help="make every predicted gripper change (default: at most one after an action's first keypoint, "
                         "ExecutorConfig.one_change)")
    ap.add_argument("--regrasp", type=int, default=ExecutorConfig.regrasp, metavar="N",
                    help="a grasp gone wrong (the hand stopped short, or closed on nothing) is undone and the action "
                         f"started over, up to N times (ExecutorConfig.regrasp, default {ExecutorConfig.regrasp})")
    ap.add_argument("--retries", type=int, default=ExecutorConfig.retries, metavar="N",
                    help="an action of --retry-actions that the --locator grounder finds undone when the policy says done "
                         f"is started over, up to N times (ExecutorConfig.retries, default {ExecutorConfig.retries}; 0: never)")
    executor_actions(ap, "retry_actions", "the actions tried again")
    ap.add_argument("--no-square-push", dest="square_push", action="store_false",
                    help="an empty fist pushes with the fingers as predicted (default: it turns them across the push "
                         "first, ExecutorConfig.square_push)")
    ap.add_argument("--fine", metavar="FINE_CHECKPOINT",
                    help="refine the policy's first keypoints with this fine stage (python -m policy.fine)")
    ap.add_argument("--locator", metavar="GROUNDER_CHECKPOINT",
                    help="locate the action's arguments with this grounder's `locate` (its own positions replace the "
                         "policy encoder's: anchors and pair geometry)")
    ap.add_argument("--refine-locator", nargs="?", const="all", default=None, metavar="A,B|all|none",
                    help="the actions whose --locator positions are first refined from the full-resolution frames "
                         "(grounding.refine; alone: all; default: the policy's, policy.learned.REFINED_ACTIONS)")
    ap.add_argument("--locator-stand", type=float, default=None, metavar="M",
                    help="refined arguments of kinds that stand must have a part rising this high above the table, "
                         "else they are sought where one does (grounding.refine.RefineConfig.stand; 0: not asked; "
                         "default: the policy's, policy.learned.STAND)")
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
        check_seeds(args.seed_base, max(args.trials, 1), args.max_attempts)
        if args.retries < 0:
            raise BadInput("--retries must be >= 0")
        looking, again = (action_list(flag, value) for flag, value in
                          (("--refine-actions", args.refine_actions), ("--retry-actions", args.retry_actions)))
        chosen = {"refine": args.refine, "refine_actions": looking, "relax": args.relax, "turn_first_deg": args.turn_first,
                  "grip_in_place": args.grip_in_place, "one_change": args.one_change, "regrasp": args.regrasp,
                  "square_push": args.square_push, "retries": args.retries, "retry_actions": again}
        listed = ("refine_actions", "retry_actions")
        default = lambda k: list(getattr(ExecutorConfig, k)) if k in listed else getattr(ExecutorConfig, k)  # noqa: E731
        executor = {k: v for k, v in chosen.items() if v != default(k)}
        config = prepare(out, args.checkpoint, args.seed_base, tasks, args.max_attempts, executor, args.fine,
                         args.locator, args.refine_locator, args.locator_stand)
        dataset = dataset_metrics(args.checkpoint, args.data) if args.data else None
        write_config(out, config)
    except BadInput as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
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
    print(f"{len(jobs)} trials to run ({done} already done), {args.workers} worker(s)", flush=True)
    from tqdm import tqdm
    bar = tqdm(total=len(jobs), disable=args.no_progress, unit="trial", desc="trials")
    ok = fail = 0
    pool = None
    try:
        if args.workers > 1 and len(jobs) > 1:
            pool = mp.get_context("spawn").Pool(args.workers, maxtasksperchild=20)
            results = pool.imap_unordered(run_trial, jobs)
        else:
            pool, results = None, map(run_trial, jobs)
        for r in results:
            bar.update(1)
            ok += r["success"] is True
            fail += r["success"] is False
            bar.set_postfix(success=ok, failed=fail)
            if r["status"] != "ok":
                tqdm.write(f"  {r['action_name']} trial {r['trial']} ({r['task']}): {r['cause']}: {r['message'][:200]}")
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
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
