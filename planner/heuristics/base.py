"""The heuristic interface the search engines call."""
from __future__ import annotations

from ..task import Task


class Heuristic:
    """Estimate of the cost from a state to the goal.

    ``evaluate(state, atoms, applicable)`` returns ``(h, preferred)``: ``h`` is an int, or None
    when the state provably cannot reach the goal; ``preferred`` lists operators (ids, a subset
    of ``applicable``) the heuristic recommends, empty when it has none or ``applicable`` is None.
    Path-dependent heuristics also get ``notify(parent, op, child)`` for every transition the
    search follows, before the child is evaluated.
    """

    name = "heuristic"
    admissible = False
    path_dependent = False
    has_preferred = False

    def __init__(self, task: Task) -> None:
        self.task = task

    def evaluate(self, state: int, atoms: list[int], applicable: list[int] | None = None
                 ) -> tuple[int | None, list[int]]:
        raise NotImplementedError

    def notify(self, parent: int | None, op: int | None, child: int) -> None:
        """A transition parent --op--> child was followed (parent None: the initial state)."""
