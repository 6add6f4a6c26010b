"""Tasks: seeded scenes, goals over the scene's objects, expert solutions the planner agrees with."""
from __future__ import annotations

import numpy as np
import pytest

from planner import load_domain, make_problem
from planner.validator import validate
from sim.expert import supports
from sim.predicates import true_atoms
from sim.tasks import TASKS, get_task, plan_for
from sim.world import World, WorldConfig

# Actions the expert has no keypoint generator for (see docs/dataset.md): none left.
UNSUPPORTED: dict[str, set[str]] = {}


def test_the_eleven_tasks_cover_every_action_of_the_domain():
    assert len(TASKS) == 11
    actions = {s.name for s in load_domain("tabletop").schemas}
    used = {a.name for t in TASKS.values() for a in t.solution(t.scene(0))}
    assert used == actions
    with pytest.raises(KeyError, match="stack_blocks"):
        get_task("stack_block")


@pytest.mark.parametrize("name", ["stack_wine", "open_drawer"])
def test_task_scenes_stay_within_the_arms_reach(name):
    task = get_task(name)
    lo, hi = task.reach
    for seed in range(20):
        for o in task.scene(seed).objects:
            assert lo <= np.hypot(o.pose.x, o.pose.y) <= hi, (seed, o.name)


def test_slide_pad_is_placed_near_the_block():
    task = get_task("slide_block_to_target")
    for seed in range(20):
        scene = task.scene(seed)
        b, p = scene.object("block1").pose, scene.object("pad1").pose
        assert task.distance[0] <= np.hypot(b.x - p.x, b.y - p.y) <= task.distance[1]


@pytest.mark.parametrize("name", list(TASKS))
def test_scene_goal_solution_and_plan(name):
    task = get_task(name)
    scene = task.scene(0)
    assert task.scene(0) == scene and task.scene(1) != scene
    objects = task.objects(scene)
    for lit in task.goal(scene):
        assert set(lit.atom.args) <= set(objects), lit
    world = World(scene, WorldConfig(cameras=None))
    world.step(0.3)
    snap = world.snapshot()
    assert not task.achieved(scene, snap), "the goal already holds at the start"
    domain = load_domain("tabletop")
    problem = make_problem(domain, objects, true_atoms(snap), task.goal(scene), name=name)
    check = validate(domain, problem, task.solution(scene))
    assert check.ok, f"the expert solution is not a valid plan from the grounded state: {check.message}"
    plan = plan_for(task, scene, snap)
    assert validate(domain, problem, plan).ok
    missing = {a.name for a in supports(plan)}
    assert missing == UNSUPPORTED.get(name, set()), f"expert cannot execute {missing} of {plan}"


def test_training_palette_is_unchanged_and_held_out_colours_are_new():
    from sim.scene import HELDOUT_COLORS, TRAIN_COLORS
    assert TRAIN_COLORS == ("red", "green", "blue", "yellow", "orange", "purple", "cyan", "magenta", "brown", "pink",
                            "olive", "navy", "teal")
    assert not set(HELDOUT_COLORS) & set(TRAIN_COLORS)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_harder_scene_variations(name):
    """Held-out colours only, and one distractor more than any training scene of the task; the
    default variation is the training scene itself."""
    from sim.scene import HELDOUT_COLORS, TRAIN_COLORS
    from sim.tasks import SceneVariation
    task = get_task(name)
    for seed in range(3):
        train = task.scene(seed)
        assert train == task.scene(seed, SceneVariation())
        colourful = [o for o in train.objects if o.kind_info.colorful]
        assert all(o.color in TRAIN_COLORS for o in colourful)
        hard = task.scene(seed, SceneVariation(colors="heldout", extra_distractors=1))
        assert all(o.color in HELDOUT_COLORS for o in hard.objects if o.kind_info.colorful)
        assert len(hard.objects) >= len(task.kinds) + task.max_distractors + (name != "slide_block_to_target")
    with pytest.raises(ValueError, match="colors"):
        SceneVariation(colors="neon")


def test_camera_jitter_turns_each_camera_by_the_angle():
    from sim.cameras import DEFAULT_CAMERAS
    from sim.generate import GenerationConfig
    rng = np.random.default_rng(0)
    for cam in DEFAULT_CAMERAS:
        j = cam.jittered(np.radians(5.0), rng)
        a, b = np.subtract(cam.target, cam.eye), np.subtract(j.target, j.eye)
        assert np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))) == pytest.approx(5.0)
        assert j.eye == cam.eye and j.parent == cam.parent
    with pytest.raises(ValueError, match="camera_jitter"):
        GenerationConfig(camera_jitter=90.0)


def test_opening_room_covers_the_way_a_drawer_opens():
    from sim.scene import ObjectSpec, Pose, SceneSpec, opening_room
    scene = SceneSpec((ObjectSpec("drawer", "drawer1", Pose(0.65, 0.2, yaw=0.1)), ObjectSpec("button", "button1", Pose(0.4, -0.2))))
    room = opening_room(scene)
    inside = lambda p: any(np.linalg.norm(np.asarray(p) - c) <= r for c, r in room)
    front = np.array([0.65, 0.2]) - 0.11 * np.array([np.cos(0.1), np.sin(0.1)]) * 2.2   # 24 cm out along its -x
    assert inside(front) and inside((0.65, 0.2))
    assert not inside((0.65, -0.1)) and not inside((0.4, -0.2))   # beside it; the button sweeps nothing
