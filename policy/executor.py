"""Closed-loop execution of one symbolic action by a keypoint policy.

    executor = PolicyExecutor(policy)                 # any KeypointPolicy
    outcome = executor.execute(world, Action("pick", "block1"), references=refs)

Each round: observe, ask the policy for the next end-effector keypoint and whether the action is
done; stop when it says done, else move there with the simulator's motion planner
(`sim.motion.MotionPlanner.move_to_keypoint`: IK, a path, physics) and go on. Moves are the
expert's kinds (`sim.expert`, `linear_move`): a collision-free transit to an action's first
keypoint, straight lines after it (approach, contact, push, retreat), so a slide's push pushes
instead of steering around the object; actions that start with the hand on a fixture's handle
(`STRAIGHT_FROM_START`) move in straight lines throughout. An
unreachable keypoint ends the action as a failure with the motion planner's cause, never a
crash; a policy that never says done stops after a keypoint budget (`budget_factor` times the
expert's keypoint count for that action) with cause `keypoint_budget`.

Looking again (`refine` > 0): a keypoint predicted at least `refine_distance` from the hand is
approached only `refine_fraction` of the way (same move kind, gripper unchanged), observed from
there and predicted again for the same step, up to `refine` times; then the last prediction is
executed. Predictions from nearer are sharper (the wrist camera sees the target larger; the
policy learned from intermediate observations on the way to every keypoint), as visual servoing.
These re-predictions do not count towards the keypoint budget: at most `refine` per keypoint; where
the pose on the way has no IK solution, the keypoint is approached without the second look. Only
the actions in `refine_actions` look again (default: lift, whose one keypoint is a free-space target
that only perception places; on validation seeds, with the grounder as locator, lift 28 -> 30 of 30,
while a held bottle or block stopped near its goal is a state the policy did not learn from: put-in
25 -> 12, docs/policy/locator.md; and slide-on, whose push is re-aimed 70% of the way from where the
block then is, every expert push's intermediate observations being labelled with its end: 83 -> 85 of 90
validation trials with its arguments' positions refined, docs/policy/slide_val.md). The move on the way
keeps the predicted rotation (a push on the way turned square first made 83 of those 90).

Reaching as near as the arm can (`relax` > 0): when the motion planner finds no IK solution for a
predicted keypoint (`ik_infeasible`), the executor tries the same position with the rotation turned
only part of the way from the hand's (fractions k / (relax + 1), from the largest down, `toward`),
as a real arm's controller settles for the nearest reachable pose; where none is reachable the
action fails with the planner's cause, as without it.

Turning first (`turn_first_deg` > 0): an open hand (so an empty one) whose next straight-line move also turns
it by more than that angle turns in place first, then moves straight (an approach predicted from
afar is the least precise keypoint: the descent from it then does not sweep the fingers sideways
through what they are about to grasp). Moves with the gripper closed (carrying, turning a handle,
pouring) are left as they are.

Pushing square (`square_push`, on by default): a straight, level move of at least `push_distance` by an
empty fist (the gripper closed on nothing, by its own opening: a slide's push) first turns the fist
where it is so that its fingers lie across the move, the way the expert pushes (`sim.expert`: slide-on),
then pushes. The policy's yaw for a fist is its least precise output, and a fist pushing with a
corner first turns the block off its line.

Gripping in place (`grip_in_place`, on by default): a predicted keypoint after an action's first that
opens or closes the gripper is executed where the hand is (only the fingers move), as every grasp
and release of the expert is (`sim.expert`: the closing and the opening keypoints repeat the pose
before them). The policy's own pose for it would move the hand off the pose it was just refined
to. A first keypoint's gripper is set on arrival, as the expert's are (push and slide-on close
the hand into a fist on the way to the button or the block).

One gripper change (`one_change`, on by default): after its first keypoint an action opens or closes
the hand at most once (every action of the expert: a grasp closes once, a release opens once); a
later predicted change is not made (the hand keeps what it holds, or keeps off what it let go).

Grasping again (`regrasp` > 0, 1 by default): a grasp that went wrong, as the robot's own joint state tells, is
undone and the action starts over from its first keypoint, up to `regrasp` times within the same
keypoint budget (the retreat counts as a keypoint). It went wrong when the hand is about to close
(after the action's first keypoint) but stopped more than `stall` short of where its last move went
(the fingers came down on the object instead of around it), or when a closing caught nothing (the
fingers' opening below `empty_width`).
Undoing: the gripper opens, the hand backs off `retreat` along its approach axis.

Trying again (`retries` > 0, 1 by default, for the actions in `retry_actions`: slide-on): when the
policy says such an action is done, the executor's `monitor` (`policy.monitor.EffectsMonitor`: the
learned grounder on the cameras' images) is asked whether its add effects hold; where they do not
and the budget still has room for a whole attempt (the expert's keypoint count), the hand goes back
to its gripper and pose at the action's start (the gripper first, where the hand is: a fist lets go
of a block caught between its fingers instead of carrying it off; then a transit; neither was
predicted by the policy, so neither counts in the budget) and the action starts over from its first
keypoint, on the objects as the first attempt left them: a slide whose block turned aside and was
passed by the fist is pushed again from behind where it lies. Back where it began, the policy sees
the hand as it learned its first keypoints; predicted from where the first attempt ended, right
above the block, those came down on it (docs/policy/slide_retry.md). Without a monitor (no grounder
given), no action is tried again.

A policy that `needs_kinds` (the learned one whose locator asks standing and flat kinds for their
height, `policy.learned.STAND`) is also given the problem's objects' PDDL types, as the planner knows them.

`PolicyExecutor` implements the loop's skill-executor interface (`integration.interfaces`)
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
from sim.skill import KEYPOINT_BUDGET, Outcome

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
    # optional `needs_kinds` (True): predict also takes `kinds`, the problem's objects' PDDL types (name -> type)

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


def toward(X_WE: np.ndarray, target: Keypoint, fraction: float) -> Keypoint:
    """`target` with its rotation only `fraction` of the way from the hand's (X_WE, 4x4): its
    position and gripper as they are."""
    turned = partway(X_WE, target, fraction, target.gripper_open)
    return Keypoint(np.asarray(target.position, float), turned.quaternion, target.gripper_open)


def turn_angle_deg(R_WE: np.ndarray, target: Keypoint) -> float:
    """The angle (degrees) between the hand's rotation R_WE (3x3) and `target`'s."""
    from sim.keypoint import quaternion_to_matrix
    R = R_WE.T @ quaternion_to_matrix(target.quaternion)
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1) / 2))))


@dataclass(frozen=True)
class ExecutorConfig:
    budget_factor: float = 2.0       # keypoint budget: this times EXPERT_KEYPOINTS[action]
    done_threshold: float = 0.5
    refine: int = 1                  # re-predictions of a keypoint on the way to it (0: none)
    refine_actions: tuple[str, ...] | None = ("lift", "slide-on")   # the actions that look again (None: every one)
    refine_distance: float = 0.05    # m: only of keypoints at least this far from the hand
    refine_fraction: float = 0.7     # share of the way moved before predicting again
    relax: int = 0                   # an unreachable rotation: tries turned part of the way (0: none)
    turn_first_deg: float = 0.0      # an open hand's straight move turning more than this turns in place first (0: off)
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
        if not self.turn_first_deg >= 0:
            raise ValueError(f"turn_first_deg must be >= 0, got {self.turn_first_deg!r}")
        if not isinstance(self.relax, int) or self.relax < 0:
            raise ValueError(f"relax must be a non-negative integer, got {self.relax!r}")
        if not isinstance(self.refine, int) or self.refine < 0:
            raise ValueError(f"refine must be a non-negative integer, got {self.refine!r}")
        if self.refine_actions is not None:
            if isinstance(self.refine_actions, str) or not all(isinstance(a, str) for a in self.refine_actions):
                raise ValueError(f"refine_actions must be action names (or None: every action), got {self.refine_actions!r}")
            object.__setattr__(self, "refine_actions", tuple(self.refine_actions))    # a JSON list reads back
        if not 0.0 < self.refine_fraction < 1.0 or not self.refine_distance > 0:
            raise ValueError(f"refine_fraction in (0, 1) and refine_distance > 0, got "
                             f"{self.refine_fraction}, {self.refine_distance}")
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
                 monitor=None):
        """`monitor`: whether an action's effects hold, `holds(observation, action, objects, references)`
        (`policy.monitor.EffectsMonitor`), for trying `retry_actions` again; None: never again."""
        self.policy = policy
        self.config = config
        self.seed = seed
        self.monitor = monitor
        self._motion = None

    def looks_again(self, action_name: str) -> bool:
        """Whether far keypoints of this action are approached part of the way and predicted again."""
        only = self.config.refine_actions
        return self.config.refine > 0 and (only is None or action_name in only)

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
            self._motion = MotionPlanner(world, seed=self.seed)
        refs = dict(references or {})    # every object's: a policy may look at the whole scene (policy.learned)
        budget = self.budget(action)
        t0 = world.time

        kinds = {"kinds": self._objects(world)} if getattr(self.policy, "needs_kinds", False) else {}

        def ask(step: int) -> Prediction | Outcome:
            obs = world.observe() if self.policy.needs_observation else None
            try:
                return self.policy.predict(obs, action, refs, step, **kinds)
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
                for _ in range(self.config.refine if self.looks_again(action.name) else 0):
                    here = world.ee_pose()
                    if np.linalg.norm(pred.keypoint.position - here.translation()) < self.config.refine_distance:
                        break
                    try:
                        self._motion.move_to_keypoint(partway(here.GetAsMatrix4(), pred.keypoint,
                                                              self.config.refine_fraction, self._motion.gripper_open()),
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
        """Move to `keypoint` (turning first, with `turn_first_deg`); with `relax`, an unreachable
        rotation is turned less (module doc)."""
        from sim.motion import MotionFailure
        c, motion = self.config, self._motion
        X = motion.world.ee_pose().GetAsMatrix4()
        if c.square_push and linear:
            keypoint = self._squared(X, keypoint)
        if (c.turn_first_deg > 0 and linear and keypoint.gripper_open and motion.gripper_open()
                and np.linalg.norm(keypoint.position - X[:3, 3]) > 0.01
                and turn_angle_deg(X[:3, :3], keypoint) > c.turn_first_deg):
            motion.move_to_keypoint(Keypoint(X[:3, 3].copy(), keypoint.quaternion, True), linear=True)
        try:
            motion.move_to_keypoint(keypoint, linear=linear)
            return
        except MotionFailure as err:
            if err.cause != "ik_infeasible" or not c.relax:
                raise
            first = err
        X_WE = motion.world.ee_pose().GetAsMatrix4()
        for k in range(c.relax, 0, -1):
            try:
                motion.move_to_keypoint(toward(X_WE, keypoint, k / (c.relax + 1)), linear=linear)
                return
            except MotionFailure as err:
                if err.cause != "ik_infeasible":
                    raise
        raise first
