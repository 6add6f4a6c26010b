"""Heuristics: each maps a state to an estimate of its cost-to-goal (None: a proven dead end).

    blind      0 at goal states, else the cheapest operator cost (admissible)
    goalcount  number of unsatisfied goal atoms
    hmax       max over goals of the relaxed cost (admissible)
    hadd       sum over goals of the relaxed cost
    ff         cost of a relaxed plan extracted from h^add supporters; preferred operators
    lmcut      landmark-cut (admissible)
    landmark   landmark count as in LAMA (path-dependent); preferred operators

`make(name, task)` builds one by name.
"""
from __future__ import annotations

from ..task import Task
from .base import Heuristic
from .landmarks import LandmarkCount
from .lmcut import LMCut
from .relaxation import AdditiveHeuristic, FFHeuristic, MaxHeuristic
from .simple import BlindHeuristic, GoalCountHeuristic

HEURISTICS: dict[str, type[Heuristic]] = {
    "blind": BlindHeuristic,
    "goalcount": GoalCountHeuristic,
    "hmax": MaxHeuristic,
    "hadd": AdditiveHeuristic,
    "ff": FFHeuristic,
    "lmcut": LMCut,
    "landmark": LandmarkCount,
}


def make(name: str, task: Task) -> Heuristic:
    try:
        return HEURISTICS[name](task)
    except KeyError:
        raise ValueError(f"unknown heuristic '{name}' (choose from {', '.join(HEURISTICS)})") from None


__all__ = ["Heuristic", "HEURISTICS", "make"]
