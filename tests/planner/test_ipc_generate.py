"""The IPC-style domains and their seeded instance generators (planner.ipc)."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pddlpy
import pytest

from planner.ipc import fast_downward_script
from planner.ipc.generate import GENERATORS, blocksworld, domain_path, generate, main

REPO = Path(__file__).resolve().parents[2]
SIZES = {"blocksworld": 6, "gripper": 4, "logistics": 4, "miconic": 4, "rovers-lite": 5,
         "ferry": 4}
CASES = [(name, seed) for name in GENERATORS for seed in (1, 2)]


def test_every_domain_has_a_file_and_a_size():
    assert set(SIZES) == set(GENERATORS)
    for name in GENERATORS:
        assert domain_path(name).is_file()


@pytest.mark.parametrize("name", list(GENERATORS))
def test_same_seed_same_text_other_seed_other_text(name):
    size = SIZES[name] + 2
    assert generate(name, size, 7) == generate(name, size, 7)
    assert generate(name, size, 7) != generate(name, size, 8)


def test_cli_writes_the_same_text_in_a_fresh_process(tmp_path):
    out = tmp_path / "p.pddl"
    subprocess.run([sys.executable, "-m", "planner.ipc.generate", "logistics", "--size", "5",
                    "--seed", "3", "--out", str(out)], cwd=REPO, check=True)
    assert out.read_text() == generate("logistics", 5, 3)


def test_bad_input_is_rejected_with_the_field_named(capsys):
    with pytest.raises(ValueError, match="unknown IPC domain 'sokoban'"):
        generate("sokoban", 3, 0)
    with pytest.raises(ValueError, match="n_balls"):
        generate("gripper", 0, 0)
    with pytest.raises(SystemExit):
        main(["blocksworld", "--size", "0"])
    assert "--size 0" in capsys.readouterr().err


def test_blocksworld_states_are_well_formed():
    text = blocksworld(12, 5)
    init = text[text.index(":init"):text.index(":goal")]
    for b in (f"b{i}" for i in range(1, 13)):
        below = re.findall(rf"\((?:on {b} \w+|ontable {b})\)", init)
        above = re.findall(rf"\(on \w+ {b}\)", init)
        clear = re.findall(rf"\(clear {b}\)", init)
        assert len(below) == 1, b  # rests on exactly one thing
        assert len(above) + len(clear) == 1, b  # either something on it or clear


@pytest.mark.parametrize("name,seed", CASES)
def test_instance_parses_with_pddlpy(tmp_path, name, seed):
    problem = tmp_path / f"{name}.pddl"
    problem.write_text(generate(name, SIZES[name], seed))
    dp = pddlpy.DomainProblem(str(domain_path(name)), str(problem))
    assert dp.initialstate() and dp.goals()
    objects = dp.worldobjects()
    for atom in dp.initialstate() | dp.goals():
        for arg in atom.predicate[1:]:
            assert arg in objects, (name, atom)  # every argument is a declared object/constant


@pytest.mark.parametrize("name,seed", CASES)
def test_fast_downward_solves_the_instance(tmp_path, name, seed):
    try:
        fd = fast_downward_script()
    except FileNotFoundError as e:  # the benchmark extra is not installed
        pytest.skip(str(e))
    problem = tmp_path / "problem.pddl"
    problem.write_text(generate(name, SIZES[name], seed))
    plan = tmp_path / "plan"
    proc = subprocess.run(
        [sys.executable, str(fd), "--plan-file", str(plan), "--sas-file",
         str(tmp_path / "out.sas"), "--alias", "lama-first", str(domain_path(name)),
         str(problem)], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    steps = [ln for ln in plan.read_text().splitlines() if ln.startswith("(")]
    assert steps  # no generated instance is already solved in its initial state
