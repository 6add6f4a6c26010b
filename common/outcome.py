"""`Outcome`: how one symbolic action's execution went, as every skill executor reports it.

Skill executors live in different packages (the expert's in `integration`, the learned policy's in
`policy`), and `policy/` must not import `integration/`: the type they share lives here. `cause`
names why an action did not complete: one of `sim.motion.FAILURE_CAUSES`, or `keypoint_budget` (a
closed-loop policy never said it was done).
"""
from __future__ import annotations

from dataclasses import dataclass

KEYPOINT_BUDGET = "keypoint_budget"


@dataclass(frozen=True)
class Outcome:
    """The executor's own account (the loop then checks the action's effects in the grounded
    state: `completed` does not mean the effects hold)."""

    completed: bool
    cause: str | None = None      # why not completed (see the module doc)
    message: str = ""
    keypoints: int = 0            # keypoints moved to
    sim_seconds: float = 0.0      # simulated time the action took
