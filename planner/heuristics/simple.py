"""Blind and goal-count heuristics."""
from __future__ import annotations

from .base import Heuristic


class BlindHeuristic(Heuristic):
    name = "blind"
    admissible = True

    def __init__(self, task) -> None:
        super().__init__(task)
        self.min_cost = min((op.cost for op in task.operators), default=0)

    def evaluate(self, state, atoms, applicable=None):
        return (0 if self.task.is_goal(state) else self.min_cost), []


class GoalCountHeuristic(Heuristic):
    name = "goalcount"

    def evaluate(self, state, atoms, applicable=None):
        g = self.task.goal_mask
        return (g & ~state).bit_count(), []
