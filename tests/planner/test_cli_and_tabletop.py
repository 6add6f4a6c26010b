"""The command line (output format, exit codes) and the tabletop domain's task problems."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from planner import ALIASES, Action, Atom, Status, load_domain, make_problem, parse_problem, solve
from planner.ipc.generate import domain_path, generate
from planner.pddl import DOMAINS_DIR
from planner.validator import read_plan, validate

REPO = Path(__file__).resolve().parents[2]
TABLETOP = Path(DOMAINS_DIR) / "tabletop.pddl"
PROBLEMS = sorted((Path(DOMAINS_DIR) / "tabletop").glob("*.pddl"))
TASKS = ["stack_blocks", "pick_and_lift", "slide_block_to_target", "turn_tap", "sweep_to_dustpan",
         "meat_off_grill", "stack_wine", "push_buttons", "close_jar", "pour_from_cup_to_cup",
         "open_drawer"]


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "planner", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd or REPO, timeout=120)


def test_cli_prints_an_ipc_plan_with_statistics_and_writes_the_plan_file(tmp_path):
    prob = tmp_path / "bw.pddl"
    prob.write_text(generate("blocksworld", 8, 3))
    out = run(domain_path("blocksworld"), prob, "--plan-file", tmp_path / "plan")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    plan = [l for l in lines if l.startswith("(")]
    assert plan and all(l.endswith(")") for l in plan)
    for key in ("Expanded: ", "Generated: ", "Plan length: ", "Time: parse"):
        assert any(l.startswith(key) for l in lines), key
    assert read_plan((tmp_path / "plan").read_text()) == [Action.parse(l) for l in plan]
    check = subprocess.run([sys.executable, "-m", "planner.validator", domain_path("blocksworld"),
                            prob, tmp_path / "plan"], capture_output=True, text=True)
    assert check.returncode == 0 and "plan valid" in check.stdout


def test_cli_exit_codes(tmp_path):
    bad = tmp_path / "bad.pddl"
    bad.write_text("(define (problem p) (:domain blocksworld) (:objects a - block) (:init (on a)) (:goal (clear a)))")
    out = run(domain_path("blocksworld"), bad)
    assert out.returncode == 31 and "bad.pddl:1:" in out.stderr and "takes 2 argument" in out.stderr
    assert "Traceback" not in out.stderr
    out = run(domain_path("blocksworld"), bad, "--json")   # --json: one object whatever happens
    reply = json.loads(out.stdout)
    assert out.returncode == reply["exit_code"] == 31 and reply["status"] == "bad_input"
    assert "takes 2 argument" in reply["message"]
    unsolvable = tmp_path / "u.pddl"
    unsolvable.write_text("(define (problem p) (:domain blocksworld) (:objects a b - block)"
                          " (:init (ontable a) (ontable b) (clear a) (clear b) (handempty))"
                          " (:goal (and (on a b) (on b a))))")
    assert run(domain_path("blocksworld"), unsolvable).returncode == 11
    big = tmp_path / "big.pddl"
    big.write_text(generate("blocksworld", 40, 1))
    out = run(domain_path("blocksworld"), big, "--alias", "bfs", "--time-limit", "0.5")
    assert out.returncode == 23 and "time limit" in out.stdout
    assert run(domain_path("blocksworld"), big, "--heuristic", "nope").returncode == 2
    assert run(tmp_path / "missing.pddl", big).returncode == 31


def test_cli_help_lists_every_option_alias_and_exit_code():
    out = run("--help")
    assert out.returncode == 0
    for word in ["--search", "--heuristic", "--time-limit", "--memory-limit", "--plan-file",
                 "--alias", "exit codes", *ALIASES]:
        assert word in out.stdout, word


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.stem)
@pytest.mark.parametrize("alias", ["lama-first", "lazy-ff", "optimal"])
def test_every_tabletop_problem_solves_and_validates(problem, alias):
    d = load_domain("tabletop")
    p = parse_problem(problem, d)
    r = solve(d, p, alias=alias, time_limit=60)
    assert r.solved, r.message
    assert validate(d, p, r.plan).ok


def test_all_task_problems_exist():
    assert set(TASKS) <= {p.stem for p in PROBLEMS}
    assert sum(p.stem.startswith("compose_") for p in PROBLEMS) >= 3


def test_tabletop_plans_use_the_expected_skills():
    d = load_domain("tabletop")
    expect = {"close_jar": ["pick", "screw-in"], "turn_tap": ["grasp", "turn-on"],
              "open_drawer": ["grasp", "open-drawer"], "pour_from_cup_to_cup": ["pick", "pour"],
              "sweep_to_dustpan": ["pick", "sweep"], "stack_wine": ["pick", "put-in"],
              "meat_off_grill": ["pick-from", "place"], "slide_block_to_target": ["slide-on"],
              "pick_and_lift": ["pick", "lift"], "push_buttons": ["push", "push"],
              "stack_blocks": ["pick", "put-on", "pick", "put-on"]}
    for task, skills in expect.items():
        r = solve(d, parse_problem(Path(DOMAINS_DIR) / "tabletop" / f"{task}.pddl", d), alias="optimal")
        assert [a.name for a in r.plan] == skills, task


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.stem)
def test_the_default_planner_finds_shortest_plans_on_the_tabletop_problems(problem):
    # the robot executes every step: a satisficing plan with a detour costs seconds of motion
    d = load_domain("tabletop")
    p = parse_problem(problem, d)
    assert len(solve(d, p).plan) == len(solve(d, p, alias="optimal").plan)


def test_a_goal_one_step_away_ends_lazy_search_at_once():
    # after (pick block1) the relaxed plan prefers (put-on ...), which undoes holding; lift
    # reaches the goal directly and the lazy search takes it when generating successors
    d = load_domain("tabletop")
    p = make_problem(d, {"block1": "block", "marker1": "marker"},
                     [Atom("free"), Atom("ground", "block1"), Atom("ground", "marker1"),
                      Atom("clear", "block1"), Atom("clear", "marker1")],
                     [Atom("holding", "block1"), Atom("above", "block1", "marker1")])
    for alias in ("lama-first", "lazy-ff"):
        assert [str(a) for a in solve(d, p, alias=alias).plan] == ["(pick block1)", "(lift block1 marker1)"]


def test_stack_five_in_a_given_order_is_solved_optimally():
    d = load_domain("tabletop")
    p = parse_problem(Path(DOMAINS_DIR) / "tabletop" / "compose_stack_five.pddl", d)
    assert solve(d, p, alias="optimal").cost == 10


def test_python_api_builds_a_problem_from_atoms_and_returns_actions():
    d = load_domain("tabletop")
    objs = {"cup1": "cup", "cup2": "cup", "pad1": "pad"}
    init = [Atom("free"), Atom("ground", "cup1"), Atom("ground", "cup2"), Atom("ground", "pad1"),
            Atom("clear", "cup1"), Atom("clear", "cup2"), Atom("clear", "pad1"), Atom("empty", "cup2")]
    goal = [~Atom("empty", "cup2"), Atom("on", "cup1", "pad1")]
    r = solve(d, make_problem(d, objs, init, goal))
    assert r.status is Status.SOLVED
    assert r.plan == [Action("pick", "cup1"), Action("pour", "cup1", "cup2"), Action("put-on", "cup1", "pad1")]
    # a goal the domain cannot reach from this state: no plan, no crash
    r = solve(d, make_problem(d, objs, init[1:], [Atom("holding", "cup1")]))
    assert r.status is Status.UNSOLVABLE


def test_validator_rejects_wrong_plans():
    d = load_domain("tabletop")
    p = parse_problem(Path(DOMAINS_DIR) / "tabletop" / "close_jar.pddl", d)
    assert validate(d, p, [Action("pick", "lid1"), Action("screw-in", "lid1", "jar1")]).ok
    v = validate(d, p, [Action("screw-in", "lid1", "jar1")])
    assert not v.ok and v.failed_step == 0 and "(holding lid1)" in v.message
    v = validate(d, p, [Action("pick", "lid1"), Action("place", "lid1")])
    assert not v.ok and "goal" in v.message
    assert "no action 'fly'" in validate(d, p, [Action("fly", "lid1")]).message
    assert "is a jar" in validate(d, p, [Action("pick", "jar1")]).message
    assert "unknown object" in validate(d, p, [Action("pick", "ghost")]).message


def test_apply_action_predicts_effects_for_monitoring():
    from planner import NotApplicable, apply_action
    d = load_domain("tabletop")
    p = parse_problem(Path(DOMAINS_DIR) / "tabletop" / "stack_blocks.pddl", d)
    objects = {**d.constants, **p.objects}
    s1 = apply_action(d, objects, p.init, Action("pick", "block2"))
    assert ("holding", "block2") in s1 and ("free",) not in s1 and ("ground", "block2") not in s1
    s2 = apply_action(d, objects, s1, Action("put-on", "block2", "block1"))
    assert {("on", "block2", "block1"), ("free",), ("clear", "block2")} <= s2
    assert ("clear", "block1") not in s2
    with pytest.raises(NotApplicable, match=r"\(free\) is false"):
        apply_action(d, objects, s1, Action("pick", "block3"))
