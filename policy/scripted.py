"""`ExpertPolicy`: the motion-planning expert's own keypoints as a `KeypointPolicy` (a sanity row).

    policy = ExpertPolicy(world, upcoming=rest_of_plan)
    outcome = PolicyExecutor(policy).execute(world, action)

At keypoint 0 of an action it asks the expert's keypoint generator (`sim.expert.GENERATORS`) for
the action's segments, computed from the live world exactly as `sim.expert.Expert.execute` does
(with the plan's later actions as context), then hands them out one per step and says done after
the last. It reads the world, not the observation (privileged: for measuring the executor and
the evaluation, as `integration.interfaces.ExpertExecutor` measures the loop).

What the closed-loop executor cannot express is lost, by design, so that this row measures what a
learned policy predicting the same keypoints could reach: the expert's grasp checks (`slipped`)
and its `undo` retrace. (Move kinds are the expert's: `policy.executor.linear_move`, checked against the expert's
traces.) An optional
segment (a pour's last roll) that is not reachable now is skipped, as the expert skips it.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from planner import Action
from policy.executor import Prediction

class ExpertPolicy:
    """The expert's keypoints for each action, from the live `world` (see the module doc)."""

    name = "expert"
    needs_observation = False

    def __init__(self, world, upcoming: Sequence[Action] = (), seed: int = 0):
        self.world = world
        self.upcoming = list(upcoming)
        self.seed = seed
        self._expert = None
        self._segments: list = []
        self._next = 0

    def _expert_for(self, world):
        from sim.expert import Expert
        if self._expert is None or self._expert.world is not world:
            self._expert = Expert(world, seed=self.seed, record=False)
        return self._expert

    def predict(self, observation, action: Action, references: Mapping[str, np.ndarray],
                step: int) -> Prediction:
        from sim.expert import GENERATORS, Context
        from sim.motion import MotionFailure
        expert = self._expert_for(self.world)
        if step == 0:
            if action.name not in GENERATORS:
                raise ValueError(f"the expert has no keypoints for {action}")
            try:
                self._segments = GENERATORS[action.name](Context(expert, self.upcoming), action.args)
            except MotionFailure as err:   # e.g. no free spot: the policy fails, the executor says why
                raise RuntimeError(str(err)) from None
            self._next = 0
        while (self._next < len(self._segments) and self._segments[self._next].optional
               and not expert.motion.reachable([self._segments[self._next].keypoint])[0]):
            self._next += 1
        if self._next >= len(self._segments):
            from sim.keypoint import Keypoint
            here = Keypoint.from_matrix(self.world.ee_pose().GetAsMatrix4(), expert.motion.gripper_open())
            return Prediction(here, 1.0)
        seg = self._segments[self._next]
        self._next += 1
        return Prediction(seg.keypoint, 0.0)
