"""Inspection: where doubt matters, the wrist camera looks at the objects concerned from above and the
grounder grounds again.

An atom *matters* when the next action's precondition or the goal names it; it is *doubtful* when
the belief gives it a probability in [low, high]. Before acting and before a replan, the loop
(`integration.loop`) asks `Inspector.look` to place the wrist camera `height` above the centre of
the objects those atoms name (where the grounder last saw them), pointing down, the hand's yaw
tried in quarter turns from its current one; the move is planned around what the cameras' depth
shows (`sim.obstacles`, motion from perception only), and a held object stays held. The grounder
then reads the new observation: its inputs lift every camera's depth with that camera's own
calibration, so the wrist camera's new pose is an input like any other.

This is not the executor's look-again (`policy.executor`), which re-predicts a keypoint on the
way to it: an inspection changes no keypoint, only what the belief knows.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from planner import Action, Atom, Literal, action_preconditions


@dataclass(frozen=True)
class InspectionConfig:
    low: float = 0.2              # an atom is doubtful when its probability lies in [low, high]
    high: float = 0.8
    height: float = 0.30          # m: the wrist camera above the objects' centre
    per_decision: int = 2         # inspections before one decision (acting, replanning, saying done)

    def __post_init__(self):
        if not 0.0 < self.low < self.high < 1.0:
            raise ValueError(f"InspectionConfig: need 0 < low < high < 1, got {self.low}, {self.high}")
        if self.height <= 0.05 or self.per_decision < 0:
            raise ValueError(f"InspectionConfig: height > 0.05 m and per_decision >= 0, got {self.height}, "
                             f"{self.per_decision}")


def mattering(domain, objects: Mapping[str, str], action: Action | None, goal: Sequence[Literal]) -> set[Atom]:
    """The atoms the next `action`'s precondition (None: no action) and the goal name."""
    out = {g.atom for g in goal}
    if action is not None:
        positive, negative = action_preconditions(domain, objects, action)
        out |= {Atom(t[0], *t[1:]) for t in positive | negative}
    return out


def doubtful(probabilities: Mapping[Atom, float], atoms: Iterable[Atom], config: InspectionConfig) -> list[Atom]:
    """Those of `atoms` whose probability lies in the doubtful band, sorted."""
    return sorted((a for a in atoms if a in probabilities and config.low <= probabilities[a] <= config.high), key=str)


class Inspector:
    """Moves the wrist camera over a point, planning around what the cameras' depth shows."""

    def __init__(self, world, config: InspectionConfig = InspectionConfig(), seed: int = 0):
        from sim.motion import MotionPlanner
        from sim.obstacles import PerceptionConfig
        self.world, self.config = world, config
        self.planner = MotionPlanner(world, seed=seed, perception=PerceptionConfig())
        self._X_GC: np.ndarray | None = None
        self._before: tuple[np.ndarray, np.ndarray] | None = None   # the arm before the last look (q, X_WE)

    def wrist_in_hand(self) -> np.ndarray:
        """The wrist camera's pose in the grasp frame (4, 4): its calibration X_WC beside the hand's
        forward kinematics, from one observation (hand-eye calibration, once)."""
        if self._X_GC is None:
            X_WC = np.asarray(self.world.observe().cameras["wrist"].X_WC, float)
            self._X_GC = np.linalg.inv(self.world.ee_pose().GetAsMatrix4()) @ X_WC
        return self._X_GC

    def poses(self, target: np.ndarray) -> list:
        """Keypoints that put the wrist camera `height` from `target`, looking at it, for the hand's yaw
        in quarter turns from its current one (nearest first); the gripper as it is. An open hand
        looks straight down; a closed one (it may hold something: a cup from the side, a lid) keeps
        its tilt, turning only about the vertical, so what it holds is neither tipped nor spilt, and
        looks along the camera's own axis (no pose where that axis is level or points up)."""
        from sim.keypoint import Keypoint
        X_GC = self.wrist_in_hand()
        offset = X_GC[:3, 3]
        R_now = self.world.ee_pose().rotation().matrix()
        target = np.asarray(target, float)
        if not self.planner.gripper_open():
            out = []
            for k in (0, 1, -1, 2):
                c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
                R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_now
                axis = R @ X_GC[:3, 2]                          # the camera's optical axis in the world
                if axis[2] > -0.2:                              # level or up: the table is not in view
                    continue
                X = np.eye(4)
                X[:3, :3], X[:3, 3] = R, target - self.config.height * axis - R @ offset
                out.append(Keypoint.from_matrix(X, False))
            return out
        yaw = float(np.arctan2(R_now[1, 1], R_now[0, 1]))      # the finger axis' direction
        eye = target + np.array([0.0, 0.0, self.config.height])
        out = []
        for k in (0, 1, -1, 2):
            a = yaw + k * np.pi / 2
            y, z = np.array([np.cos(a), np.sin(a), 0.0]), np.array([0.0, 0.0, -1.0])
            R = np.column_stack([np.cross(y, z), y, z])
            X = np.eye(4)
            X[:3, :3], X[:3, 3] = R, eye - R @ offset
            out.append(Keypoint.from_matrix(X, self.planner.gripper_open()))
        return out

    def look(self, target: np.ndarray) -> tuple[bool, str, float]:
        """(moved, what happened, wall seconds): the first reachable of `poses(target)`; `back` returns."""
        from sim.motion import MotionFailure
        t = time.perf_counter()
        self._before = (np.array(self.world.q(), float), self.world.ee_pose().GetAsMatrix4())   # its own joint state
        why = "no pose"
        for kp in self.poses(target):
            try:
                self.planner.move_to_keypoint(kp, linear=False)
                return True, f"wrist camera over ({target[0]:.3f}, {target[1]:.3f}, {target[2]:.3f})", time.perf_counter() - t
            except MotionFailure as err:
                why = f"{err.cause}: {err}"
        return False, why, time.perf_counter() - t

    def back(self) -> tuple[bool, float]:
        """(moved, wall seconds): the arm back to its configuration before the last `look`, so that the next
        action starts where it would have started (planned around the depth, as `look`)."""
        from sim.keypoint import Keypoint
        from sim.motion import MotionFailure
        t = time.perf_counter()
        if self._before is None:
            return False, 0.0
        (q, X), self._before = self._before, None
        try:
            self.planner.move_to_configuration(q)
            return True, time.perf_counter() - t
        except MotionFailure:
            pass
        try:                                                    # the same hand pose, by another configuration
            self.planner.move_to_keypoint(Keypoint.from_matrix(X, self.planner.gripper_open()), linear=False)
            return True, time.perf_counter() - t
        except MotionFailure:
            return False, time.perf_counter() - t
