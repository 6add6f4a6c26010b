"""Shared helpers for the planner tests: IPC instances on disk and a plan checker."""
from __future__ import annotations

import pytest

from planner import parse_domain, parse_problem, validate
from planner.ipc.generate import domain_path, generate



@pytest.fixture
def instance(tmp_path):
    """instance(name, size, seed) -> (domain, problem) parsed from generated files."""
    def make(name: str, size: int, seed: int):
        p = tmp_path / f"{name}-{size}-{seed}.pddl"
        p.write_text(generate(name, size, seed))
        d = parse_domain(domain_path(name))
        return d, parse_problem(p, d)
    return make


@pytest.fixture
def assert_valid():
    """assert_valid(domain, problem, result): solved, and the independent validator agrees."""
    def check(domain, problem, result):
        assert result.solved, (result.status, result.message)
        v = validate(domain, problem, result.plan)
        assert v.ok, v.message
    return check
