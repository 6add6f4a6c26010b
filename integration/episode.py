"""One episode from a name: task (or composition, or kinds + goal, or scene file), seed, modes ->
a settled world, the grounder and the executor, the loop, and what it leaves on disk.

Shared by `python -m integration.run_task` and `python -m integration.benchmark`, so both run
exactly the same episode for the same (task, seed, modes).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from planner import Literal, PDDLError, load_domain
from planner.pddl import parse_problem_text
from sim.scene import SceneError, SceneSpec

from integration.interfaces import ExpertExecutor, Grounder, OracleGrounder, SkillExecutor
from integration.loop import Episode, EpisodeResult, LoopConfig

from grounding import DEFAULT_CHECKPOINT as GROUNDING_CHECKPOINT
from policy import DEFAULT_CHECKPOINT as POLICY_CHECKPOINT, DEFAULT_FINE as FINE_CHECKPOINT, DEFAULT_LOCATOR as LOCATOR_CHECKPOINT
NONE = "none"                      # a part of the learned policy left out (--fine-checkpoint none, ...)
GROUNDINGS = ("oracle", "learned")
POLICIES = ("expert", "learned")


class BadInput(ValueError):
    """A task, kind, goal, scene file or mode that cannot be used (exit 2); the message names it."""


def quiet_drake() -> None:
    """Keep Drake's informational log lines ("Allocating contexts ...") off the terminal."""
    logging.getLogger("drake").setLevel(logging.WARNING)


@dataclass(frozen=True)
class EpisodeSpec:
    task: str | None = None              # a task or composition name
    kinds: tuple[str, ...] | None = None  # with goal: a seeded random scene of these kinds
    goal: str | None = None              # "(and ...)" over the scene's object names
    scene_file: str | None = None        # a SceneSpec YAML/JSON file (with task or goal)
    seed: int = 0
    grounding: str = "oracle"
    policy: str = "expert"
    grounding_checkpoint: str | None = None   # learned grounding's checkpoint (default: the committed one)
    policy_checkpoint: str | None = None      # learned policy's checkpoint (default: the committed one)
    fine_checkpoint: str | None = None        # its fine stage (policy.fine; default: the committed one when there
                                              # is one; "none": without)
    locator_checkpoint: str | None = None     # the grounder that places its arguments (policy.learned; default:
                                              # the policy's committed locator when there is one; "none": the
                                              # policy encoder's own positions)
    belief: str | None = None                 # a fitted belief model (integration.belief; default: the committed
                                              # one with learned grounding, none with oracle; "none": each
                                              # reading stands alone)
    inspect: bool | None = None               # with a belief: inspect doubts that matter (integration.inspection;
                                              # default: wherever there is a belief; False: never)


def parse_goal(text: str, objects: dict[str, str]) -> list[Literal]:
    """Goal literals from "(and ...)" (or one literal) over `objects`; BadInput names the problem."""
    domain = load_domain("tabletop")
    body = text.strip()
    if not body.startswith("("):
        raise BadInput(f"--goal: expected a PDDL condition such as \"(and (on block2 block1))\", got {text!r}")
    objs = " ".join(f"{n} - {t}" for n, t in objects.items())
    head = f"(define (problem goal) (:domain tabletop) (:objects {objs}) (:init) (:goal "
    try:
        return list(parse_problem_text(head + body + "))", domain, file="--goal").goal_literals())
    except PDDLError as err:
        at = f" at column {err.col - len(head) + 1}" if err.col is not None and err.col >= len(head) else ""
        raise BadInput(f"--goal {text!r}{at}: {err.message} (objects: {', '.join(objects)})") from None


def resolve(spec: EpisodeSpec):
    """(task object, scene) for `spec`; BadInput for anything unknown or malformed."""
    from sim import objects as lib
    from sim.tasks import TaskError
    from sim.tasks.compositions import GoalTask
    try:
        if spec.scene_file is not None:
            try:
                scene = SceneSpec.load(spec.scene_file)
            except FileNotFoundError:
                raise BadInput(f"--scene {spec.scene_file}: no such file") from None
            except SceneError as err:
                raise BadInput(f"--scene: {err}") from None
            objects = {o.name: o.pddl_type for o in scene.objects}
            if spec.goal is not None:
                task = GoalTask(tuple(o.kind for o in scene.objects), parse_goal(spec.goal, objects),
                                name=Path(spec.scene_file).stem)
            elif spec.task is not None:
                task = _task(spec.task)
                named = {x for g in task.goal(scene) for x in g.atom.args} - set(objects)
                if named:
                    raise BadInput(f"--scene {spec.scene_file}: task {spec.task}'s goal names "
                                   f"{', '.join(sorted(named))}, not in the scene")
            else:
                raise BadInput("--scene needs --goal (or --task for the goal)")
            return task, scene
        if spec.kinds is not None:
            if spec.goal is None:
                raise BadInput("--kinds needs --goal")
            for k in spec.kinds:
                if k not in lib.KINDS:
                    raise BadInput(f"--kinds: unknown kind {k!r}; kinds: {', '.join(lib.KINDS)}")
            task = GoalTask(tuple(spec.kinds), [])
            scene = task.scene(spec.seed)
            task = GoalTask(tuple(spec.kinds), parse_goal(spec.goal, task.objects(scene)))
            return task, scene
        if spec.goal is not None:
            raise BadInput("--goal needs --kinds or --scene (a task brings its own goal)")
        task = _task(spec.task)
        return task, task.scene(spec.seed)
    except TaskError as err:
        raise BadInput(str(err)) from None


def _task(name):
    from sim.tasks import get_task
    try:
        return get_task(name)
    except KeyError as err:
        raise BadInput(f"--task: {err.args[0]}") from None


def checkpoint(mode: str, path: str | Path | None = None) -> Path:
    """The checkpoint of a learned mode ("grounding" or "policy"): `path`, else the committed one;
    BadInput, naming the path and what makes it, when it is missing (a learned mode never falls back)."""
    default, make = {"grounding": (GROUNDING_CHECKPOINT, "python -m grounding.train"),
                     "policy": (POLICY_CHECKPOINT, "python -m policy.train")}[mode]
    path = default if path is None else Path(path)
    if not path.is_file():
        other = "oracle" if mode == "grounding" else "expert"
        shown = path.relative_to(default.parents[2]) if path == default else path
        raise BadInput(f"--{mode} learned: no checkpoint at {shown} "
                       f"({'not trained yet: ' if path == default else 'made by '}{make}); use --{mode} {other}")
    return path


def make_grounder(spec: EpisodeSpec, world) -> Grounder:
    if spec.grounding == "oracle":
        return OracleGrounder(world)
    import grounding  # the grounding package provides load_grounder(checkpoint) -> Grounder
    return grounding.load_grounder(checkpoint("grounding", spec.grounding_checkpoint))


def make_executor(spec: EpisodeSpec) -> SkillExecutor:
    if spec.policy == "expert":
        return ExpertExecutor(spec.seed)
    import policy  # the policy package provides load_executor(checkpoint, fine) -> SkillExecutor
    return policy.load_executor(checkpoint("policy", spec.policy_checkpoint), fine_checkpoint(spec),
                                locator_checkpoint(spec))


def optional_checkpoint(value: str | None, default: Path, flag: str, made_by: str, without: str) -> Path | None:
    """A part of the learned policy: the file `value`, None for "none", else `default` when there is
    one; BadInput naming `flag` for a named file that is missing."""
    if value == NONE:
        return None
    if value is None:
        return default if default.is_file() else None
    path = Path(value)
    if not path.is_file():
        raise BadInput(f"{flag} {path}: no such file ({made_by}; '{NONE}' {without})")
    return path


def fine_checkpoint(spec: EpisodeSpec) -> Path | None:
    """The learned policy's fine stage: `spec.fine_checkpoint`, else the committed one when there is
    one; None for "none"."""
    return optional_checkpoint(spec.fine_checkpoint, FINE_CHECKPOINT, "--fine-checkpoint",
                               "made by python -m policy.train.fine train", "runs the policy without one")


def locator_checkpoint(spec: EpisodeSpec) -> Path | None:
    """The grounder that places the learned policy's arguments: `spec.locator_checkpoint`, else the
    policy's committed locator when there is one; None for "none"."""
    return optional_checkpoint(spec.locator_checkpoint, LOCATOR_CHECKPOINT, "--locator-checkpoint",
                               "a grounder, made by python -m grounding.train", "lets the policy place the arguments itself")


BELIEF = Path(__file__).with_name("belief.json")     # the committed belief model (integration.fit_belief)


def belief_file(spec: EpisodeSpec) -> Path | None:
    """The belief model `spec`'s episodes fuse readings with: its own, else the committed one with
    learned grounding (oracle readings need none); None for "none"."""
    if spec.belief is None:
        return BELIEF if spec.grounding == "learned" else None
    return None if spec.belief == "none" else Path(spec.belief)


def inspects(spec: EpisodeSpec) -> bool:
    """Whether `spec`'s episodes inspect: as asked, else wherever they keep a belief."""
    return (belief_file(spec) is not None) if spec.inspect is None else spec.inspect


def belief_model(spec: EpisodeSpec):
    """The episode's `integration.belief.BeliefModel` (None without one); BadInput naming the file."""
    path = belief_file(spec)
    if path is None:
        return None
    from integration.belief import BeliefModel
    if not path.is_file():
        raise BadInput(f"--belief {path}: no such file (made by python -m integration.fit_belief)")
    try:
        return BeliefModel.load(path)
    except ValueError as err:
        raise BadInput(f"--belief {err}") from None


def learned_checkpoints(spec: EpisodeSpec) -> list[Path]:
    """The checkpoints an episode of `spec`'s modes loads (BadInput for a missing one)."""
    paths = []
    if spec.grounding == "learned":
        paths.append(checkpoint("grounding", spec.grounding_checkpoint))
    if spec.policy == "learned":
        paths += [checkpoint("policy", spec.policy_checkpoint), fine_checkpoint(spec), locator_checkpoint(spec)]
    return [p for p in paths if p is not None]


def used_files(spec: EpisodeSpec) -> list[Path]:
    """Every file an episode of `spec` runs with: its checkpoints and its belief model."""
    belief = belief_file(spec)
    return learned_checkpoints(spec) + ([belief] if belief else [])


def check_modes(spec: EpisodeSpec) -> None:
    """BadInput now, before any world is built, for an unknown mode or a missing checkpoint."""
    if spec.grounding not in GROUNDINGS:
        raise BadInput(f"--grounding {spec.grounding!r}: choose from {', '.join(GROUNDINGS)}")
    if spec.policy not in POLICIES:
        raise BadInput(f"--policy {spec.policy!r}: choose from {', '.join(POLICIES)}")
    paths = learned_checkpoints(spec)
    belief_model(spec)
    if spec.inspect and belief_file(spec) is None:
        raise BadInput("--inspect needs a belief (an inspection looks at what the belief doubts): learned "
                       "grounding's default, or --belief FILE")
    from common.checkpoints import CheckpointError, verify
    for path in paths:
        if path is not None:
            try:
                verify(path)
            except CheckpointError as err:
                raise BadInput(str(err)) from None


def run_episode(spec: EpisodeSpec, config: LoopConfig = LoopConfig(), out: str | Path | None = None,
                record: str | Path | None = None, meshcat=None,
                listeners: tuple[Callable[[dict], None], ...] = ()) -> EpisodeResult:
    """Build, settle, run and score one episode. `out`: write log.jsonl and storyboard.png there;
    `record`: a Meshcat HTML recording; `meshcat`: a live viewer."""
    from sim.cameras import DEFAULT_CAMERAS, CameraConfig
    from sim.tasks import SETTLE
    from sim.world import World, WorldConfig
    from integration.artifacts import EventLog, Storyboard
    from integration.inspection import InspectionConfig

    t0 = time.perf_counter()
    check_modes(spec)
    task, scene = resolve(spec)
    grounder_needs_images = spec.grounding == "learned"
    if grounder_needs_images or spec.policy == "learned":     # the dataset's cameras: what the models read
        cameras = CameraConfig()
    elif out is not None:
        cameras = CameraConfig(width=192, height=192, cameras=tuple(c for c in DEFAULT_CAMERAS if c.name == "front"))
    else:
        cameras = None
    if record is not None and meshcat is None:
        from pydrake.geometry import Meshcat, MeshcatParams
        meshcat = Meshcat(MeshcatParams())
    world = World(scene, WorldConfig(cameras=cameras), meshcat=meshcat)
    if meshcat is not None:
        frame_table(meshcat)
        if record is not None:
            from sim.viewer import start_recording
            start_recording(world)
    world.step(SETTLE)
    world.seal()     # truth only where declared: the oracle, the expert, a disturbance, the scorer (sim.world)
    references = {}
    if grounder_needs_images or spec.policy == "learned":
        from sim.references import canonical_views
        references = dict(canonical_views(scene, seed=spec.seed))
    sinks = list(listeners)
    log = story = None
    if out is not None:
        log = EventLog(Path(out) / "log.jsonl")
        story = Storyboard(world)
        sinks += [log, story]
    episode = Episode(world, task.name, task.goal(scene), task.objects(scene), make_grounder(spec, world),
                      make_executor(spec), config, references, spec.seed,
                      on_event=lambda e: [s(e) for s in sinks], belief=belief_model(spec),
                      inspection=InspectionConfig() if inspects(spec) else None)
    episode.result.wall_seconds = time.perf_counter() - t0   # building and settling
    try:
        result = episode.run()
    finally:
        if log is not None:
            log.close()
        if story is not None:
            story.save(Path(out) / "storyboard.png", f"{task.name} seed {spec.seed}: {spec.grounding} + {spec.policy}")
        if record is not None:
            from sim.viewer import save_recording
            save_recording(world, record)
    return result


def frame_table(meshcat) -> None:
    """Point Meshcat's camera at the table from the front-left, robot in view."""
    meshcat.SetCameraPose([1.4, 0.9, 0.9], [0.45, 0.0, 0.05])
