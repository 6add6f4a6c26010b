"""The loop's monitoring and scoring with executors and grounders that misbehave on purpose,
compositions as tasks, and the benchmark's resumption."""
import json

import numpy as np
import pytest

from integration.benchmark import main as benchmark, summarise, wilson
from integration.episode import EpisodeSpec, parse_goal, resolve
from integration.interfaces import ExpertExecutor, Grounder, OracleGrounder, Outcome, SkillExecutor
from integration.loop import Episode, LoopConfig
from planner import Atom
from sim.tasks import composition_names, get_task, plan_for, settled_world


class DoNothing:
    """An executor whose every action 'completes' without moving: the monitor must see it."""

    name = "do-nothing"

    def execute(self, world, action, upcoming=(), references=None):
        world.step(0.1)
        return Outcome(True, None, "", 0, 0.1)


class BelievesGoal(OracleGrounder):
    """The simulator's state plus the goal's atoms: a grounding that sees success where there is none."""

    name = "believes-goal"

    def __init__(self, world, goal):
        super().__init__(world)
        self.goal = goal

    def ground(self, observation, objects, references):
        probs = super().ground(observation, objects, references)
        for g in self.goal:
            probs[g.atom] = 0.0 if g.negated else 1.0
        return probs


def _episode(task_name, seed, grounder=OracleGrounder, executor=None, **config):
    """An episode of `task_name`; `grounder` is made from (world, goal) or from the world alone."""
    task = get_task(task_name)
    scene = task.scene(seed)
    world = settled_world(scene)
    goal = task.goal(scene)
    g = grounder(world, goal) if grounder is BelievesGoal else grounder(world)
    events = []
    ep = Episode(world, task.name, goal, task.objects(scene), g, executor or ExpertExecutor(seed),
                 LoopConfig(**config), seed=seed, on_event=events.append)
    return ep, events


def test_protocols_are_met_by_the_oracle_and_the_expert():
    assert isinstance(OracleGrounder(None), Grounder)
    assert isinstance(ExpertExecutor(), SkillExecutor)
    assert isinstance(DoNothing(), SkillExecutor)


def test_an_action_without_effect_is_noticed_and_the_budget_ends_the_episode():
    ep, events = _episode("turn_tap", 0, executor=DoNothing(), replans=2)
    r = ep.run()
    assert not r.success and r.cause == "replans_exhausted"
    assert r.replans == 2 and r.actions == 3 and r.steps_done == 0
    monitors = [e for e in events if e["event"] == "monitor"]
    assert all(not m["effects_hold"] and "(holding tap1)" in m["missing"] for m in monitors)


def test_without_replanning_a_failed_action_ends_the_episode():
    ep, _ = _episode("turn_tap", 0, executor=DoNothing(), replans=0)
    r = ep.run()
    assert r.actions == 1 and r.replans == 0 and r.cause == "replans_exhausted"


def test_a_goal_believed_but_not_reached_is_a_false_success():
    ep, _ = _episode("turn_tap", 0, grounder=BelievesGoal)
    r = ep.run()
    assert r.believed and not r.achieved and r.false_success and not r.success
    assert r.cause == "false_success" and "(open tap1)" in r.reason


def test_plans_are_optimal_and_fast_on_the_compositions():
    """The loop's plans are A* LM-cut's (optimal) within milliseconds: never longer than
    lama-first's, on every composition's settled start state."""
    from planner import load_domain, make_problem, solve
    from sim.predicates import true_atoms
    domain = load_domain("tabletop")
    for name in composition_names():
        task = get_task(name)
        scene = task.scene(0)
        problem = make_problem(domain, task.objects(scene), true_atoms(settled_world(scene).snapshot()), task.goal(scene))
        opt = solve(domain, problem, alias="optimal", time_limit=2.0)
        lama = solve(domain, problem, alias="lama-first")
        assert opt.solved and len(opt.plan) <= len(lama.plan), name
        assert sum(opt.times.values()) < 2.0, name


def test_compositions_are_tasks_with_seeded_scenes_and_plans():
    assert len(composition_names()) >= 8
    pddl = {"compose_bowl_then_button", "compose_kitchen", "compose_pour_then_place", "compose_stack_five"}
    assert pddl <= set(composition_names())
    for name in composition_names():
        task = get_task(name)
        assert task.scene(4) == task.scene(4) and task.scene(4) != task.scene(5)
        plan = plan_for(task, task.scene(4), settled_world(task.scene(4)).snapshot())
        assert len(plan) >= 3, (name, plan)
    kitchen = get_task("compose_kitchen")
    assert len(plan_for(kitchen, kitchen.scene(0), settled_world(kitchen.scene(0)).snapshot())) >= 10


def test_goal_parsing():
    objects = {"block1": "block", "bowl1": "bowl", "jar1": "jar"}
    goal = parse_goal("(and (in block1 bowl1) (not (open jar1)))", objects)
    assert [str(g.atom) for g in goal] == ["(in block1 bowl1)", "(open jar1)"] and goal[1].negated
    assert [str(g.atom) for g in parse_goal("(free)", objects)] == ["(free)"]
    task, scene = resolve(EpisodeSpec(kinds=("block", "block", "bowl"), goal="(in block2 bowl1)", seed=3))
    assert task.goal(scene)[0].atom == Atom("in", "block2", "bowl1")
    assert scene == resolve(EpisodeSpec(kinds=("block", "block", "bowl"), goal="(in block2 bowl1)", seed=3))[1]


def test_wilson_interval():
    assert wilson(20, 20)[0] == pytest.approx(0.839, abs=1e-3)
    lo, hi = wilson(10, 20)
    assert lo == pytest.approx(0.299, abs=1e-3) and hi == pytest.approx(0.701, abs=1e-3)
    # the interval holds the rate itself, also at 0/n and n/n (a plot's error bars are never negative)
    assert all(wilson(k, n)[0] <= k / n <= wilson(k, n)[1] for n in range(1, 300) for k in (0, n // 3, n))
    s = summarise([{"success": True, "steps_done": 2, "seed": 1}, {"success": False, "steps_done": 1, "seed": 2,
                                                                    "cause": "no_plan"}])
    assert s["success_after_k"] == [1.0, 0.5] and s["failures"] == {"no_plan": 1} and s["seeds_failed"] == [2]


def test_benchmark_resumes_without_rerunning_done_episodes(tmp_path, capsys):
    args = ["--tasks", "turn_tap", "--episodes", "2", "--workers", "1", "--out", str(tmp_path)]
    assert benchmark(args) == 0
    files = sorted((tmp_path / "episodes").rglob("*.json"))
    assert len(files) == 2
    stamps = [f.stat().st_mtime_ns for f in files]
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["oracle+expert_replans3"]["turn_tap"]["episodes"] == 2
    capsys.readouterr()
    assert benchmark(args) == 0
    assert "0 episodes to run (2 already done)" in capsys.readouterr().out
    assert [f.stat().st_mtime_ns for f in files] == stamps
    assert benchmark(args[:3] + ["3"] + args[4:]) == 0          # one more episode: only it runs
    assert len(list((tmp_path / "episodes").rglob("*.json"))) == 3
    assert (tmp_path / "results.md").read_text().count("turn_tap") >= 2 and (tmp_path / "success.png").is_file()


def test_episodes_are_deterministic_and_replans_zero_is_the_first_try():
    """The benchmark's "first try" column rests on this: the same (task, seed, modes) runs the
    same episode, and a budget changes nothing before the first replan."""
    from integration.episode import run_episode
    spec = EpisodeSpec(task="stack_blocks", seed=2)
    a = run_episode(spec, LoopConfig(replans=3, disturb_after=1, seed=2))
    b = run_episode(spec, LoopConfig(replans=3, disturb_after=1, seed=2))
    c = run_episode(spec, LoopConfig(replans=0, disturb_after=1, seed=2))
    assert a.success and a.replans == 1 and a.sim_seconds == b.sim_seconds and a.plans == b.plans
    assert not c.success and c.cause == "replans_exhausted" and c.plans == a.plans[:1]


class Noisy(OracleGrounder):
    """The simulator's state with every atom's truth flipped with probability `p`: a grounding
    that is sometimes wrong, as a learned one will be."""

    name = "noisy"

    def __init__(self, world, p=0.03, seed=0):
        super().__init__(world)
        self.p, self.rng = p, np.random.default_rng(seed)

    def ground(self, observation, objects, references):
        probs = super().ground(observation, objects, references)
        return {a: (1.0 - v) if self.rng.random() < self.p else v for a, v in probs.items()}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wrong_grounding_never_crashes_the_loop(seed):
    """Whatever a grounding believes, the episode ends with a result and a reason (it may fail,
    and a false belief in the goal is reported as a false success)."""
    ep, events = _episode("stack_blocks", seed, grounder=lambda w: Noisy(w, seed=seed))
    r = ep.run()
    assert events[-1]["event"] == "end"
    assert r.success or r.reason
    # success is judged by the simulator, never by the (noisy) grounding
    task = get_task("stack_blocks")
    assert r.achieved == task.success(ep.world)
    assert not (r.success and not task.success(ep.world))


def test_the_loop_passes_every_upcoming_action_to_the_expert():
    """Executed one action at a time, the first put-in still leaves room for the second (it sees
    the whole rest of the plan, not only the next action): seed 2000001 failed when it did not."""
    ep, _ = _episode("compose_bowl_two_blocks", 2000001)
    r = ep.run()
    assert r.success and r.replans == 0, r.reason


def test_a_held_handle_is_let_go_and_nothing_is_put_where_a_drawer_opens():
    """Disturbing a grasped fixture lets go of its handle (and moves nothing else); what a
    disturbance puts down stays out of the drawer's way out (a lid put there ended in the drawer)."""
    from sim.scene import opening_room
    from sim.snapshot import free_spot
    ep, events = _episode("compose_drawer_then_put", 0, disturb_after=1)
    result = ep.run()
    what = [e["what"] for e in events if e["event"] == "disturbance"]
    assert what == ["released drawer1"] and result.success and result.replans >= 1
    scene = get_task("compose_drawer_then_put").scene(3)
    world = settled_world(scene)
    room = opening_room(scene)
    rng = np.random.default_rng(0)
    for _ in range(20):
        xy = free_spot(world.snapshot(), 0.04, rng, keep_out=room)
        assert xy is not None and all(np.linalg.norm(xy - c) > r + 0.04 for c, r in room)


def test_benchmark_task_selection_mixes_names_and_groups():
    from integration.benchmark import select_tasks
    names = select_tasks("stack_blocks,compositions,stack_blocks")
    assert names[0] == "stack_blocks" and names.count("stack_blocks") == 1
    assert set(names[1:]) == set(composition_names())
    with pytest.raises(KeyError, match="nope"):
        select_tasks("stack_blocks,nope")


def test_an_object_moved_in_a_scene_with_a_drawer_keeps_out_of_its_way():
    """After the drawer is open, the disturbance moves the block (the loop computes the drawer's room)."""
    from sim.scene import opening_room
    ep, events = _episode("compose_drawer_then_put", 0, disturb_after=2)
    result = ep.run()
    what = [e["what"] for e in events if e["event"] == "disturbance"]
    assert len(what) == 1 and what[0].startswith("moved block1 to"), what
    xy = np.array([float(v) for v in what[0].split("(")[1].rstrip(")").split(",")])
    scene = get_task("compose_drawer_then_put").scene(0)
    assert all(np.linalg.norm(xy - c) > r for c, r in opening_room(scene))
    assert result.success
