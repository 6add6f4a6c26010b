"""Closed-loop execution of one symbolic action by a keypoint policy.

    executor = PolicyExecutor(policy)                 # any KeypointPolicy
    outcome = executor.execute(world, Action("pick", "block1"), references=refs)

Each round: observe, ask the policy for the next end-effector keypoint and whether the action is
done; stop when it says done, else move there with the motion planner
(`sim.motion.MotionPlanner.move_to_keypoint`: IK, a path around the obstacles that the cameras'
depth shows (`sim.obstacles`), physics) and go on. Moves are the
expert's kinds (`sim.expert`, `linear_move`): a collision-free transit to an action's first
keypoint, straight lines after it; actions that start with the hand on a fixture's handle
(`STRAIGHT_FROM_START`) move in straight lines throughout. An unreachable keypoint ends the action
with the motion planner's cause, never a crash; a policy that never says done stops after
`budget_factor` times the expert's keypoint count (`keypoint_budget`).

The rules below are `ExecutorConfig` fields; what each buys on the validation seeds is in
docs/policy/executor.md.
- Looking again (`look_again`, `look_again_actions`: lift and slide-on): a keypoint at least
  `look_again_distance` away is approached `look_again_fraction` of the way, observed from there and
  predicted again, up to `look_again` times (not counted in the budget).
- Pushing square (`square_push`): a straight, level move of at least `push_distance` by an empty
  fist first turns the fist where it is so that its fingers lie across the move, as the expert pushes.
- Gripping in place (`grip_in_place`): a predicted gripper change after an action's first keypoint
  happens where the hand is, only the fingers moving, as every grasp and release of the expert.
- One gripper change (`one_change`): after its first keypoint an action opens or closes the hand at
  most once.
- Grasping again (`regrasp`): a grasp gone wrong by the robot's own joint state (the hand stopped
  more than `stall` short of its move, or closed on less than `empty_width`) is undone (open, back
  off `retreat`) and the action starts over within the same budget.
- Trying again (`retries`, `retry_actions`: slide-on): when the policy says done, the `monitor`
  (`policy.monitor.EffectsMonitor`, the learned grounder on the cameras' images) is asked whether
  the add effects hold; where not and the budget has room for a whole attempt, the hand opens, goes
  back to its pose at the action's start (neither move counted) and the action starts over.
  Without a monitor no action is tried again.

A policy that `needs_types` is also given the problem's objects' PDDL types, as the planner knows
them. `PolicyExecutor` implements the loop's skill-executor interface (`integration.interfaces`)
without importing it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from planner import Action
from sim.cameras import Observation
from sim.keypoint import Keypoint
from sim.obstacles import PerceptionConfig
from common.outcome import KEYPOINT_BUDGET, Outcome

EXPERT_KEYPOINTS: dict[str, int] = {
    "pick": 4, "pick-from": 4, "place": 4, "put-on": 4, "put-in": 4, "screw-in": 4, "lift": 1, "push": 3,
    "slide-on": 4, "grasp": 3, "turn-on": 7, "open-drawer": 3, "pour": 6, "sweep": 4,
}
"""The most keypoints the expert (`sim.expert`) uses for each action (turn-on: its turn in steps of
at most 20 degrees, then release and up); tests/policy checks it against the expert's traces."""


STRAIGHT_FROM_START = frozenset({"open-drawer", "turn-on"})
"""Actions that start with the hand on a grasped fixture's handle: the expert moves them in straight
lines from their first keypoint (every other action transits to its first keypoint)."""


def linear_move(action: str, step: int) -> bool:
    """Whether keypoint `step` of `action` is reached by a straight-line move (as the expert does)."""
    return step > 0 or action in STRAIGHT_FROM_START


@dataclass(frozen=True)
class Prediction:
    keypoint: Keypoint      # where the end effector goes next (grasp frame, gripper open/closed)
    done: float             # probability that the action is complete now (no move needed)


@runtime_checkable
class KeypointPolicy(Protocol):
    """Observation + action + the scene's reference images (every object's: the arguments' at least)
    + progress -> next keypoint."""

    needs_observation: bool
    # optional `needs_types` (True): predict also takes `types`, the problem's objects' PDDL types (name -> type)

    def predict(self, observation: Observation | None, action: Action,
                references: Mapping[str, np.ndarray], step: int) -> Prediction:
        """The next keypoint of `action` after `step` keypoints of it were reached."""
        ...


def partway(X_WE: np.ndarray, target: Keypoint, fraction: float, gripper_open: bool) -> Keypoint:
    """The pose `fraction` of the way from the hand's pose X_WE (4x4) to `target` (straight in
    position, slerp in rotation), with the gripper as `gripper_open`."""
    from sim.keypoint import matrix_to_quaternion
    q0, q1 = matrix_to_quaternion(X_WE[:3, :3]), target.quaternion
    if q0 @ q1 < 0:
        q1 = -q1
    angle = math.acos(min(1.0, float(q0 @ q1)))
    if angle < 1e-6:
        q = q1
    else:
        q = (math.sin((1 - fraction) * angle) * q0 + math.sin(fraction * angle) * q1) / math.sin(angle)
    p = X_WE[:3, 3] + fraction * (target.position - X_WE[:3, 3])
    return Keypoint(p, q / np.linalg.norm(q), gripper_open)


@dataclass(frozen=True)
class ExecutorConfig:
    budget_factor: float = 2.0       # keypoint budget: this times EXPERT_KEYPOINTS[action]
    done_threshold: float = 0.5
    look_again: int = 1                  # re-predictions of a keypoint on the way to it (0: none)
    look_again_actions: tuple[str, ...] | None = ("lift", "slide-on")   # the actions that look again (None: every one)
    look_again_distance: float = 0.05    # m: only of keypoints at least this far from the hand
    look_again_fraction: float = 0.7     # share of the way moved before predicting again
    square_push: bool = True         # an empty fist pushing sideways turns its fingers across the push first
    push_distance: float = 0.05      # m: a straight, level move of an empty fist at least this long is a push
    grip_in_place: bool = True       # a predicted gripper change happens where the hand is
    one_change: bool = True          # at most one gripper change after an action's first keypoint
    regrasp: int = 1                 # grasps gone wrong undone and the action started over (0: never)
    empty_width: float = 0.005       # m: a closed gripper opening less than this holds nothing
    stall: float = 0.01              # m: a hand about to close this far from its last move's target was stopped
    retreat: float = 0.10            # m backed off along the hand's approach axis after an empty closing
    retries: int = 1                 # an action the monitor finds undone started over (0: never)
    retry_actions: tuple[str, ...] | None = ("slide-on",)   # the actions tried again (None: every one)

    def __post_init__(self):
        if not isinstance(self.look_again, int) or self.look_again < 0:
            raise ValueError(f"look_again must be a non-negative integer, got {self.look_again!r}")
        if self.look_again_actions is not None:
            if isinstance(self.look_again_actions, str) or not all(isinstance(a, str) for a in self.look_again_actions):
                raise ValueError(f"look_again_actions must be action names (or None: every action), got {self.look_again_actions!r}")
            object.__setattr__(self, "look_again_actions", tuple(self.look_again_actions))    # a JSON list reads back
        if not 0.0 < self.look_again_fraction < 1.0 or not self.look_again_distance > 0:
            raise ValueError(f"look_again_fraction in (0, 1) and look_again_distance > 0, got "
                             f"{self.look_again_fraction}, {self.look_again_distance}")
        if not isinstance(self.retries, int) or self.retries < 0:
            raise ValueError(f"retries must be a non-negative integer, got {self.retries!r}")
        if self.retry_actions is not None:
            if isinstance(self.retry_actions, str) or not all(isinstance(a, str) for a in self.retry_actions):
                raise ValueError(f"retry_actions must be action names (or None: every action), got {self.retry_actions!r}")
            object.__setattr__(self, "retry_actions", tuple(self.retry_actions))
        if not isinstance(self.regrasp, int) or self.regrasp < 0:
            raise ValueError(f"regrasp must be a non-negative integer, got {self.regrasp!r}")
        if not self.push_distance > 0:
            raise ValueError(f"push_distance must be > 0, got {self.push_distance!r}")
        if not self.empty_width > 0 or not self.retreat > 0 or not self.stall > 0:
            raise ValueError(f"empty_width, stall and retreat must be > 0, got {self.empty_width}, {self.stall}, "
                             f"{self.retreat}")
        if self.budget_factor < 1.0:
            raise ValueError(f"budget_factor must be >= 1, got {self.budget_factor}")
        if not 0.0 < self.done_threshold < 1.0:
            raise ValueError(f"done_threshold must be in (0, 1), got {self.done_threshold}")


class PolicyExecutor:
    """A keypoint policy executing one action in closed loop (see the module doc)."""

    name = "learned"

    def __init__(self, policy: KeypointPolicy, config: ExecutorConfig = ExecutorConfig(), seed: int = 0,
                 monitor=None, perception: PerceptionConfig | None = PerceptionConfig()):
        """`monitor`: whether an action's effects hold, `holds(observation, action, objects, references)`
        (`policy.monitor.EffectsMonitor`), for trying `retry_actions` again; None: never again.
        `perception`: how the motion planner sees the obstacles from the cameras' depth
        (`sim.obstacles`); None plans around the simulator's objects (privileged, for comparison only)."""
        self.policy = policy
        self.config = config
        self.seed = seed
        self.monitor = monitor
        self.perception = perception
        self._motion = None

    def looks_again(self, action_name: str) -> bool:
        """Whether far keypoints of this action are approached part of the way and predicted again."""
        only = self.config.look_again_actions
        return self.config.look_again > 0 and (only is None or action_name in only)

    def tries_again(self, action_name: str) -> bool:
        """Whether this action is checked by the monitor when done, and started over where it failed."""
        only = self.config.retry_actions
        return self.monitor is not None and self.config.retries > 0 and (only is None or action_name in only)

    @staticmethod
    def _objects(world) -> dict[str, str]:
        """The problem's objects and their PDDL types (what the planner knows of them)."""
        return {o.name: o.pddl_type for o in world.scene.objects}

    def _undone(self, world, action: Action, refs: Mapping[str, np.ndarray]) -> bool:
        """The monitor's verdict: the action's effects do not hold."""
        return not self.monitor.holds(world.observe(), action, self._objects(world), refs)

    def budget(self, action: Action) -> int:
        return math.ceil(self.config.budget_factor * EXPERT_KEYPOINTS.get(action.name, 4))

    def execute(self, world, action: Action, upcoming: Sequence[Action] = (),
                references: Mapping[str, np.ndarray] | None = None) -> Outcome:
        from sim.motion import MotionFailure, MotionPlanner
        if self._motion is None or self._motion.world is not world:
            self._motion = MotionPlanner(world, seed=self.seed, perception=self.perception)
        refs = dict(references or {})    # every object's: a policy may look at the whole scene (policy.learned)
        budget = self.budget(action)
        t0 = world.time

        types = {"types": self._objects(world)} if getattr(self.policy, "needs_types", False) else {}

        def ask(step: int) -> Prediction | Outcome:
            obs = world.observe() if self.policy.needs_observation else None
            try:
                return self.policy.predict(obs, action, refs, step, **types)
            except (ValueError, RuntimeError) as err:
                return Outcome(False, "error", f"{action}: the policy failed at keypoint {step}: {err}", step,
                               world.time - t0)

        step, used, regrasps, retries = 0, 0, 0, 0   # the policy's progress input; keypoints moved to; restarts
        start = Keypoint.from_matrix(world.ee_pose().GetAsMatrix4(), self._motion.gripper_open())   # where it began
        whole = EXPERT_KEYPOINTS.get(action.name, 4)        # the keypoints of one whole attempt
        target = None                       # where the last move went
        changed = False                     # the gripper changed since the (re)start
        while True:
            pred = ask(step)
            if isinstance(pred, Outcome):
                return pred
            if pred.done >= self.config.done_threshold:
                if (self.tries_again(action.name) and retries < self.config.retries and budget - used >= whole
                        and self._undone(world, action, refs)):
                    try:
                        if self._motion.gripper_open() != start.gripper_open:   # its gripper as it began, in place
                            self._motion.move_to_keypoint(Keypoint.from_matrix(world.ee_pose().GetAsMatrix4(),
                                                                               start.gripper_open), linear=True)
                        self._motion.move_to_keypoint(start, linear=False)   # then the hand where it began
                    except MotionFailure as err:
                        return Outcome(False, err.cause, f"{action}: back to its start to try again: {err}", used,
                                       world.time - t0)
                    step, retries, target, changed = 0, retries + 1, None, False
                    continue
                return Outcome(True, None, "", used, world.time - t0)
            if used == budget:
                break
            linear = linear_move(action.name, step)
            try:
                for _ in range(self.config.look_again if self.looks_again(action.name) else 0):
                    here = world.ee_pose()
                    if np.linalg.norm(pred.keypoint.position - here.translation()) < self.config.look_again_distance:
                        break
                    try:
                        self._motion.move_to_keypoint(partway(here.GetAsMatrix4(), pred.keypoint,
                                                              self.config.look_again_fraction, self._motion.gripper_open()),
                                                      linear=linear)
                    except MotionFailure as err:
                        if err.cause != "ik_infeasible":
                            raise
                        break                   # no look from an unreachable pose on the way: the keypoint as it is
                    pred = ask(step)
                    if isinstance(pred, Outcome):
                        return pred
                keypoint = pred.keypoint
                change = step > 0 and keypoint.gripper_open != self._motion.gripper_open()
                if change and changed and self.config.one_change:
                    keypoint = Keypoint(keypoint.position, keypoint.quaternion, self._motion.gripper_open())
                    change = False
                closing = change and not keypoint.gripper_open          # a grasp (not a push's fist on arrival)
                again = closing and regrasps < self.config.regrasp and used < budget
                if again and target is not None and np.linalg.norm(
                        world.ee_pose().translation() - target) > self.config.stall:
                    self._back_off()                    # stopped short: the fingers are on it, not around it
                    used, step, regrasps, target, changed = used + 1, 0, regrasps + 1, None, False
                    continue
                if self.config.grip_in_place and change:
                    keypoint = Keypoint.from_matrix(world.ee_pose().GetAsMatrix4(), keypoint.gripper_open)
                self._reach(keypoint, linear)
                used, step, target = used + 1, step + 1, np.asarray(keypoint.position, float)
                changed = changed or change
                if again and used < budget and world.gripper_opening() < self.config.empty_width:
                    self._back_off()                    # closed on nothing
                    used, step, regrasps, target, changed = used + 1, 0, regrasps + 1, None, False
            except MotionFailure as err:
                return Outcome(False, err.cause, f"{action}: keypoint {used}: {err}", used, world.time - t0)
        return Outcome(False, KEYPOINT_BUDGET, f"{action}: not done after {budget} keypoints", budget,
                       world.time - t0)

    def _squared(self, X_WE: np.ndarray, keypoint: Keypoint) -> Keypoint:
        """`keypoint` with the fingers' axis turned across the move when the move is a push of an
        empty fist (closed, holding nothing by its own opening; level; at least `push_distance`),
        the fist turned so where it is first; otherwise `keypoint` unchanged."""
        from sim.keypoint import matrix_to_quaternion, quaternion_to_matrix
        c, motion = self.config, self._motion
        d = keypoint.position - X_WE[:3, 3]
        flat = np.linalg.norm(d[:2])
        if (keypoint.gripper_open or motion.gripper_open() or motion.world.gripper_opening() >= c.empty_width
                or flat < c.push_distance or abs(d[2]) > 0.5 * flat):
            return keypoint
        R = quaternion_to_matrix(keypoint.quaternion)
        z = R[:, 2]
        across = np.array([-d[1], d[0], 0.0]) / flat
        y = across - (across @ z) * z
        y /= np.linalg.norm(y)
        if y @ X_WE[:3, 1] < 0:            # the fingers are symmetric: the turn nearer the hand's own
            y = -y
        R = np.column_stack([np.cross(y, z), y, z])
        squared = Keypoint(keypoint.position, matrix_to_quaternion(R), keypoint.gripper_open)
        motion.move_to_keypoint(Keypoint(X_WE[:3, 3].copy(), squared.quaternion, False), linear=True)
        return squared

    def _back_off(self) -> None:
        """Open where the hand is, then back off `retreat` along its approach axis (its z)."""
        X = self._motion.world.ee_pose().GetAsMatrix4()
        self._motion.move_to_keypoint(Keypoint.from_matrix(X, True), linear=True)
        X[:3, 3] -= self.config.retreat * X[:3, 2]
        self._motion.move_to_keypoint(Keypoint.from_matrix(X, True), linear=True)

    def _reach(self, keypoint: Keypoint, linear: bool) -> None:
        """Move to `keypoint`; an empty fist's push turns its fingers across the push first (`square_push`)."""
        if self.config.square_push and linear:
            keypoint = self._squared(self._motion.world.ee_pose().GetAsMatrix4(), keypoint)
        self._motion.move_to_keypoint(keypoint, linear=linear)
