"""The motion-planning expert: keypoints per symbolic action, executed with `sim.motion`, annotated.

For each action of the tabletop domain a keypoint generator computes end-effector keypoints from
the objects' current poses (as RLBench's waypoints): pick = pre-grasp above, grasp, close, lift;
put-on / put-in / place = above the target, descend, open, retreat (the held object's centre over
the target; put-in: a free spot of the interior away from what is inside, as low as the hand fits;
a side-grasped cup keeps its side grasp and backs out along the hand's axis); lift = carry above the marker;
push = close, above the button, press, retreat; slide-on = close, behind the object, lower, push
to the pad, retreat; grasp = above a fixture's handle (tap lever, drawer bar), down, close;
turn-on = carry the lever around the tap's axis, open, up; open-drawer = pull along the drawer's
axis, open, up; pour = hold the side-grasped cup over the target, roll the wrist, roll back;
sweep = turn the held broom's head along the dustpan's opening, lower it behind the debris, push.
An Expert counts each action's failures in its world (`Expert.failures`): a retry after a
replan takes another grasp (`Context.attempt`), as the same one would fail alike.
`Expert.execute(plan)` runs a plan action by action (keypoints of an action
are computed when it starts), checks grasps (a lost object is `slipped`), and records annotated
observations: the start, `samples` intermediate ones on the way to every keypoint and one on
arrival at every keypoint.

Annotation convention (also docs/dataset.md): an observation's *next keypoint* is the keypoint the
arm moves to next after it; its *action* is the action that next keypoint belongs to (on arrival
at an action's last keypoint this is already the next action; the final observation points at the
last keypoint). `is_keypoint` marks the start and the arrival observations.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from pydrake.math import RotationMatrix

from planner.symbols import Action, Atom
from sim.keypoint import Keypoint, matrix_to_quaternion
from sim.motion import MotionConfig, MotionFailure, MotionPlanner
from sim.predicates import state_vector
from sim.scene import opening_room
from sim.snapshot import ObjectState, WorldSnapshot


@dataclass(frozen=True)
class ExpertConfig:
    approach: float = 0.10        # m above an object / target for pre-grasp and pre-release
    lift: float = 0.15            # m lifted after a grasp
    grasp_depth: float = 0.035    # m below an object's top, at most half its height
    release_gap: float = 0.004    # m between the held object's bottom and the support on release
    carry_height: float = 0.20    # m: lift(o, m) carries o's bottom this high above the table
    fingertip: float = 0.008      # m from the grasp frame down to the closed fingertips
    samples: int = 3              # intermediate observations on the way to each keypoint
    motion: MotionConfig = MotionConfig()


@dataclass(frozen=True)
class Segment:
    """One keypoint of an action and how to reach it."""

    keypoint: Keypoint
    linear: bool                      # straight-line move (approach/contact/retreat) or transit
    must_hold: str | None = None      # after arriving, this object must be held (else `slipped`)
    must_release: bool = False        # after arriving, nothing may be held
    undo: int | None = None           # when this keypoint cannot be reached: first retrace the arm's
                                      # way back to where the action's keypoint `undo` left it (a pour
                                      # stopped mid-roll sets the cup upright again)
    optional: bool = False            # an unreachable optional keypoint is skipped, not a failure


@dataclass
class Trace:
    """What one execution recorded; steps are (observation, state, action index, keypoint index,
    is_keypoint, object poses (N, 4, 4), object half extents (N, 3)) with indices resolved by the
    annotation convention; objects in scene order."""

    keypoints: list[Keypoint] = field(default_factory=list)
    keypoint_actions: list[int] = field(default_factory=list)
    keypoint_linear: list[bool] = field(default_factory=list)   # each keypoint's move: straight line or transit
    steps: list[tuple] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------
# Geometry helpers

def _top(o: ObjectState) -> float:
    return float(o.position[2] + np.abs(o.pose[2, :3]) @ o.half_extents)


def _bottom(o: ObjectState) -> float:
    return float(o.position[2] - np.abs(o.pose[2, :3]) @ o.half_extents)


def _yaw(o: ObjectState) -> float:
    return float(np.arctan2(o.pose[1, 0], o.pose[0, 0]))


def _finger_yaw(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 1], R[0, 1]))


def _wrap(a: float, period: float) -> float:
    """a wrapped to [-period/2, period/2)."""
    return float((a + period / 2) % period - period / 2)


class Context:
    """What generators read: the snapshot, the kinematics, the current ee pose, an rng."""

    def __init__(self, expert: "Expert", rest: list[Action] = (), attempt: int = 0):
        self.rest = list(rest)             # the plan's actions after this one
        self.failures = getattr(expert, "failures", {})
        self.attempt = attempt             # how often this action already failed in this world (a retry
                                           # takes another grasp: the same one would fail alike)
        self.next_action = self.rest[0] if self.rest else None
        self.snap: WorldSnapshot = expert.world.snapshot()
        self.kin = expert.motion.kin
        self.ee = expert.world.ee_pose().GetAsMatrix4()
        self.rng = expert.rng
        self.config = expert.config
        self.table = self.snap.table_height
        self.scene = expert.world.scene
        self.world = expert.world
        self.motion = expert.motion

    def attempt_of(self, action: Action) -> int:
        """How often `action` already failed in this world."""
        return self.failures.get(str(action), 0)

    def kp(self, p, R, gripper_open: bool) -> Keypoint:
        R = R.matrix() if isinstance(R, RotationMatrix) else np.asarray(R)
        return Keypoint(np.asarray(p, float), matrix_to_quaternion(R), gripper_open)

    def hang(self, name: str) -> float:
        """Height of the grasp frame above the held object's bottom."""
        return float(self.ee[2, 3] - _bottom(self.snap.objects[name]))

    def grasp_rotation(self, o: ObjectState) -> RotationMatrix:
        hx, hy = o.half_extents[:2]
        yaw = _yaw(o)
        kind = self.scene.object(o.name).kind
        if kind == "lid":   # across the knob's short side (its local x)
            return self.kin.top_down(yaw, symmetry=np.pi)
        nxt = self.next_action
        if kind == "bottle" and nxt is not None and nxt.name == "put-in" and nxt.args[0] == o.name:
            # round: fingers along the way to the container, so that the carry's acceleration
            # pushes against the fingers instead of swinging the bottle about them (it hangs by the neck)
            d = self.snap.objects[nxt.args[1]].position[:2] - o.position[:2]
            return self.kin.top_down(float(np.arctan2(d[1], d[0])), symmetry=np.pi)
        if abs(hx - hy) < 0.005:
            return self.kin.top_down(yaw)
        return self.kin.top_down(yaw if hx < hy else yaw + np.pi / 2, symmetry=np.pi)  # across the narrow side

    def release_rotation(self, held: ObjectState, target: ObjectState | None) -> RotationMatrix:
        """Keep the hand's orientation, turned so the held object's yaw matches the target's (mod 90 deg);
        a side grasp (the hand not pointing down: a round cup) turns about the vertical so that the
        hand points away from the robot's base towards the target, as the side pick chose."""
        if self.ee[2, 2] > -0.7:
            a = self.ee[:2, 2]
            radial = 0.0 if target is None else float(np.arctan2(target.position[1], target.position[0]))
            turn = 0.0 if target is None else _wrap(radial - float(np.arctan2(a[1], a[0])), 2 * np.pi)
            return RotationMatrix(_rz(turn) @ self.ee[:3, :3])
        turn = 0.0 if target is None else _wrap(_yaw(target) - _yaw(held), np.pi / 2)
        return self.kin.top_down(_finger_yaw(self.ee[:3, :3]) + turn, symmetry=np.pi)


LID_KNOB_GRASP_DEPTH = 0.010   # m below the lid knob's top (knob 22 mm high on the disc)
LID_RETRY_GRASP_DEPTH = 0.013  # m: a retry's deeper knob grasp (fingertips 1 mm above the disc)
RETRY_GRASP_DEPTH = 0.040      # m: a retry's top-down grasp, deeper (at most to 6 mm above the bottom)
CUP_GRASP_HEIGHT = 0.065       # m above a cup's bottom for the side grasp (lower: the hand hits the table)
SWEEP_HEAD_GAP = 0.001         # m between the broom head and the table (the dustpan's floor is 3 mm)
POUR_ANGLE = np.radians(120)   # wrist roll that pours a cup
POUR_END = POUR_ANGLE + 0.2    # the last roll, emptying it
POUR_HEIGHT = 0.06             # m the tilted cup's mouth centre lies above the target's rim
POUR_LEAD = 0.04               # m the mouth's centre stays short of the target's centre (measured:
                               # the particles leave the lip at about 1 m/s and fly 5-8 cm on)
POUR_STEPS = 3                 # keypoints of the roll (more, slower steps splashed more: measured)
POUR_CLEARANCE = 0.09          # m the cup is raised above its pouring position while upright

Generator = Callable[[Context, tuple[str, ...]], list[Segment]]


def _centre_of_mass(spec) -> np.ndarray:
    """Centre of mass of a one-link object in its base frame."""
    from sim.objects import link_inertia
    return np.asarray(link_inertia(spec.model().links[0]).get_com())


def _axis_rotation(axis, angle: float) -> np.ndarray:
    """Rotation by `angle` about the unit vector `axis` (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _side_rotation(approach: np.ndarray, fingers: np.ndarray) -> np.ndarray:
    """Hand rotation with its z along `approach` and its finger axis (y) along `fingers`."""
    return np.column_stack([np.cross(fingers, approach), fingers, approach])


def _reachable(ctx: Context, p, R) -> bool:
    return ctx.kin.solve(np.asarray(p, float), RotationMatrix(R), q_seed=ctx.world.q()) is not None


def _ik_solvable(ctx: Context, p, R) -> bool:
    """Whether the grasp frame can reach (p, R), IK restarted from the current, home and random seeds."""
    try:
        ctx.motion.solve_ik(ctx.kp(p, R, True), ctx.world.q(), q_nominal=ctx.world.q())
        return True
    except MotionFailure:
        return False


def _side_pick(ctx: Context, name: str) -> list[Segment]:
    """Cups are taken from the side (hand horizontal, fingers on two opposite walls) so that the
    mouth stays free for pouring: approach along the wall normal nearest the radial direction
    (the others when its way in collides or is out of reach); a retry takes the next feasible normal."""
    o = ctx.snap.objects[name]
    c = ctx.config
    x, y = o.position[:2]
    radial = np.arctan2(y, x)
    grasp = np.array([x, y, _bottom(o) + CUP_GRASP_HEIGHT])
    others = [v for n, v in ctx.snap.objects.items() if n != name]

    def clear(a):  # the hand's way in (from 15 cm back) keeps clear of the other objects
        for v in others:
            d = v.position[:2] - grasp[:2]
            t = np.clip(-(d @ a[:2]), 0.0, 0.15)
            if np.linalg.norm(d + t * a[:2]) < np.linalg.norm(v.half_extents[:2]) + 0.06:
                return False
        return True

    yaws = sorted((_yaw(o) + k * np.pi / 2 for k in range(4)), key=lambda w: abs(_wrap(w - radial, 2 * np.pi)))
    options = []              # (wall normal, way clear, rotation): the normals nearest the radial direction first
    for i, yaw in enumerate(yaws):
        a = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        f = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        options += [(i, clear(a), _side_rotation(a, sgn * f)) for sgn in (1, -1)]

    def pre(R):
        return grasp - c.approach * R[:, 2]

    # feasible: the pre-grasp has a collision-free IK solution (restarts from several seeds: near the
    # edge of reach one seed misses it)
    free = ctx.motion.reachable([ctx.kp(pre(R), R, True) for _, _, R in options])
    # and the hand around the cup clear of every other object (low beside the cup, its body
    # reaches 10 cm to either side of the fingers)
    around = ctx.motion.reachable([ctx.kp(grasp, R, True) for _, _, R in options], exclude=(name,))
    feasible = [ok and ok2 for ok, ok2 in zip(free, around)]
    order = sorted(range(len(options)), key=lambda j: (not feasible[j], not options[j][1], j))
    # a retry approaches along the next feasible wall normal (the same way in slipped alike)
    ways = list(dict.fromkeys(options[j][0] for j in order if feasible[j])) or [options[order[0]][0]]
    way = ways[ctx.attempt % len(ways)]
    R = options[next(j for j in order if options[j][0] == way)][2]
    return [
        Segment(ctx.kp(pre(R), R, True), linear=False),
        Segment(ctx.kp(grasp, R, True), linear=True),
        Segment(ctx.kp(grasp, R, False), linear=True, must_hold=name),
        Segment(ctx.kp(grasp + [0, 0, c.lift], R, False), linear=True, must_hold=name),
    ]


POUR_ROLLS = (-1, 1)
"""The wrist rolls pour tries, in order: -1 first, joint 7 turning down. A side pick leaves joint 7
in the upper half of its range (+-2.9 rad), where the +1 roll (about +2.3 rad on joint 7) ends at its
limit and is out of reach in about half of the scenes; -1 keeps a margin. One roll nearly everywhere
makes the demonstrations' first keypoint one point in the hand's frame rather than two, 12 cm apart,
chosen by reachability."""


def _pour(ctx: Context, args) -> list[Segment]:
    """Hold the side-grasped cup beside the target cup, roll the wrist (about the hand's
    horizontal z) in steps to POUR_ANGLE so the mouth's centre is over the target, wait, roll back;
    the roll's direction: the first of POUR_ROLLS whose whole roll is reachable."""
    name, target = args
    held, t = ctx.snap.objects[name], ctx.snap.objects[target]
    R0 = ctx.ee[:3, :3]
    a = R0[:, 2]
    if abs(a[2]) > 0.3:
        raise MotionFailure("unsupported", f"pour: {name} is not held from the side")
    # the mouth's centre relative to the grasp frame, in world axes (the cup may sit off-centre)
    mouth_offset = held.position + held.pose[:3, 2] * (_top(held) - held.position[2]) - ctx.ee[:3, 3]
    def poses(sign):  # (position, rotation) of the grasp frame at roll fraction s in [0, 1]
        roll = _axis_rotation(a, sign * POUR_ANGLE)
        side = (roll @ [0, 0, 1.0])[:2]
        side /= np.linalg.norm(side)           # where the mouth points: particles fly on that way
        G = np.array([*(t.position[:2] - POUR_LEAD * side), _top(t) + POUR_HEIGHT]) - roll @ mouth_offset
        high = G + [0, 0, POUR_CLEARANCE]      # upright, the held cup's bottom clear of the target's rim
        return lambda s: (high + (G - high) * min(s, 1.0), _axis_rotation(a, sign * POUR_ANGLE * s) @ R0)

    def feasible(at):  # IK along the roll, every 10 degrees, each seeded by the last
        q = ctx.kin.solve(at(0.0)[0], RotationMatrix(R0), q_seed=ctx.world.q())
        if q is None:
            return False
        ladder = [(p, RotationMatrix(R)) for p, R in map(at, np.linspace(0, POUR_END / POUR_ANGLE, 15)[1:])]
        path = ctx.kin.path(q, ladder)
        return path is not None and np.abs(np.diff([q] + path, axis=0)).max() < ctx.config.motion.max_joint_jump

    at = next((poses(sign) for sign in POUR_ROLLS if feasible(poses(sign))), None)
    if at is None:
        raise MotionFailure("ik_infeasible", f"pour: no wrist roll over {target} is reachable")
    n = POUR_STEPS
    fractions = [0.0] + [k / n for k in range(1, n + 1)] + [POUR_END / POUR_ANGLE, 0.0]
    out = [Segment(ctx.kp(*at(s), False), linear=k > 0, must_hold=name, undo=0 if k > 0 else None,
                   optional=s == POUR_END / POUR_ANGLE)   # the last roll only empties the rest
           for k, s in enumerate(fractions)]
    return out


def _sweep(ctx: Context, args) -> list[Segment]:
    """Turn the held broom's head to face along the dustpan's opening axis, lower it behind the
    debris (head just above the table), push through to the dustpan's middle, lift."""
    broom, debris, pan = args
    b, d, p = ctx.snap.objects[broom], ctx.snap.objects[debris], ctx.snap.objects[pan]
    c = ctx.config
    u = p.pose[:2, 0] / np.linalg.norm(p.pose[:2, 0])            # into the opening (the pan's +x)
    turn = _wrap(np.arctan2(u[1], u[0]) - _yaw(b), 2 * np.pi)     # the head is the broom's +x end
    Rz = _rz(turn)
    length = ctx.scene.object(broom).resolved_size[0]
    head = b.position + b.pose[:3, 0] * (length / 2 - 0.02)      # the head's centre (sim.objects._broom)
    offset = Rz @ (head - ctx.ee[:3, 3])                          # grasp frame -> head, after the turn
    offset[2] = 0.0
    z = ctx.ee[2, 3] + (ctx.table + SWEEP_HEAD_GAP) - _bottom(b)  # head bottom this high above the table
    R = Rz @ ctx.ee[:3, :3]
    behind = d.position[:2] - u * (float(np.abs(d.pose[:2, :2].T @ u) @ d.half_extents[:2]) + 0.02 + 0.03)
    end = p.position[:2] + u * 0.01
    start = np.array([*behind, z]) - offset
    finish = np.array([*end, z]) - offset
    return [
        Segment(ctx.kp(start + [0, 0, c.approach], R, False), linear=False, must_hold=broom),
        Segment(ctx.kp(start, R, False), linear=True, must_hold=broom),
        Segment(ctx.kp(finish, R, False), linear=True, must_hold=broom),
        Segment(ctx.kp(finish + [0, 0, c.approach], R, False), linear=True, must_hold=broom),
    ]


def _pick(ctx: Context, args) -> list[Segment]:
    name = args[0]
    if ctx.scene.object(name).kind == "cup":
        return _side_pick(ctx, name)
    o = ctx.snap.objects[name]
    c = ctx.config
    kind = ctx.scene.object(name).kind
    R = ctx.grasp_rotation(o)
    top = _top(o)
    height = top - _bottom(o)
    depth = min(c.grasp_depth, 0.5 * height)
    if kind == "lid":      # on the knob, fingertips clear of the disc
        depth = LID_KNOB_GRASP_DEPTH
    x, y = o.position[:2]
    square = kind == "lid" or abs(o.half_extents[0] - o.half_extents[1]) < 0.005
    if square:
        # either pair of faces (a lid's knob, 2 x 6 cm: across its short side, else its long one):
        # the one whose open hand at the grasp is clear of the neighbours (a finger landing on the
        # block beside, or the hand's body on a tower or an open drawer, knocks it or stops short)
        alt = RotationMatrix(_rz(np.pi / 2) @ R.matrix())
        at = np.array([x, y, top - depth])
        clear = ctx.motion.reachable([ctx.kp(at, Rc, True) for Rc in (R, alt)], exclude=(name,))
        if clear[1] and not clear[0]:
            R, alt = alt, R
    if ctx.attempt % 2 == 1:
        # a retry (the grasp before slipped): deeper, fingertips just clear of the support (a lid's
        # knob: of its disc), and the other pair of faces
        if kind == "lid":
            depth = LID_RETRY_GRASP_DEPTH
        elif kind not in ("bottle", "broom"):   # (a bottle is held by its neck, a broom by its handle)
            depth = max(depth, min(RETRY_GRASP_DEPTH, height - c.fingertip - 0.006))
        if square:
            R = alt
    if kind == "lid":      # the knob's centre (a tilted lid's knob is off its base's centre)
        knob = o.position + o.pose[:3, 2] * ctx.scene.object(name).resolved_size[1] / 2   # box centre -> knob's
        x, y = knob[:2]
    if ctx.scene.object(name).kind == "broom":   # at the centre of mass: the held broom stays level
        x, y = ctx.world.link_pose(name, "body").multiply(_centre_of_mass(ctx.scene.object(name)))[:2]
    grasp = np.array([x, y, top - depth])
    return [
        Segment(ctx.kp(grasp + [0, 0, depth + c.approach], R, True), linear=False),
        Segment(ctx.kp(grasp, R, True), linear=True),
        Segment(ctx.kp(grasp, R, False), linear=True, must_hold=name),
        Segment(ctx.kp(grasp + [0, 0, c.lift], R, False), linear=True, must_hold=name),
    ]


def _release_over(ctx: Context, name: str, xy, support_top: float, target: ObjectState | None,
                  extra_drop: float = 0.0, R=None) -> list[Segment]:
    """Carry the held object's centre over `xy`, its bottom `release_gap` (+ `extra_drop`) above
    `support_top`, down, open, up; the hand turned by `release_rotation` unless `R` is given."""
    c = ctx.config
    held = ctx.snap.objects[name]
    R = ctx.release_rotation(held, target) if R is None else R
    R = R.matrix() if isinstance(R, RotationMatrix) else R
    xy = np.asarray(xy) - (R @ ctx.ee[:3, :3].T @ (held.position - ctx.ee[:3, 3]))[:2]   # the held centre over xy
    z = support_top + ctx.hang(name) + c.release_gap + extra_drop
    p = np.array([xy[0], xy[1], z])
    side = R[2, 2] > -0.7     # a side grasp backs out along the hand's axis, as it came in
    back = p - c.approach * R[:, 2] + [0, 0, 0.02] if side else p + [0, 0, c.approach]
    return [
        Segment(ctx.kp(p + [0, 0, c.approach], R, False), linear=False, must_hold=name),
        Segment(ctx.kp(p, R, False), linear=True, must_hold=name),
        Segment(ctx.kp(p, R, True), linear=True, must_release=True),
        Segment(ctx.kp(back, R, True), linear=True),
    ]


def _put_on(ctx: Context, args) -> list[Segment]:
    name, target = args
    t = ctx.snap.objects[target]
    return _release_over(ctx, name, t.position[:2], _top(t), t)


ROUND_CONTAINERS = ("bowl", "jar", "cup")   # inner wall: a circle 1 cm inside the outer radius
HAND_HALF_DEPTH = 0.04   # m from the finger plane to the hand's faces (a drawer's cabinet front stays clear)
SPOT_GRID = 0.006        # m between candidate release spots inside a container
PUT_IN_MAX_DROP = 0.08   # m above the interior's floor that put-in may let go at, where the hand does not fit lower


def _footprint(R: np.ndarray, half: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Half extents along the horizontal unit `axes` (3, 2) of a box with rotation R and `half`."""
    return np.abs(axes.T @ R) @ half


def _inside(ctx: Context, container: str, exclude: str) -> list[str]:
    """Objects (other than `exclude`) whose centre lies in `container`'s interior box, grown by 1 cm."""
    it = ctx.scene.object(container).model().interior
    X = ctx.world.link_pose(container, it.link).GetAsMatrix4()
    grown = np.asarray(it.half) + [0.01, 0.01, 0.05]
    return [n for n, o in ctx.snap.objects.items() if n not in (exclude, container)
            and np.all(np.abs(X[:3, :3].T @ (o.position - X[:3, 3]) - it.center) <= grown)]


def _free_spot(ctx: Context, name: str, container: str, R_held: np.ndarray) -> tuple[np.ndarray, float]:
    """Where in `container`'s interior the held `name` (rotated to R_held) is released: (world
    xy of its centre, the interior's floor height). Candidates on a grid in the interior keep
    its footprint inside the walls (and, in a drawer, in front of the cabinet, with room for the
    hand); the best keeps most room to the objects already inside (to the walls when empty); an
    empty container that the plan fills again later takes the spot that leaves most room for a
    second object like this one. A round container's axes are those of the first object inside."""
    spec = ctx.scene.object(container)
    it = spec.model().interior
    X = ctx.world.link_pose(container, it.link).GetAsMatrix4()
    axes = np.column_stack([X[:3, 0], X[:3, 1]])
    inside = [ctx.snap.objects[n] for n in _inside(ctx, container, name)]
    if inside and spec.kind in ROUND_CONTAINERS:
        yaw = _yaw(inside[0])
        axes = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)], [0.0, 0.0]])
    centre = X[:3, :3] @ np.asarray(it.center) + X[:3, 3]
    floor = float(centre[2] - it.half[2])
    hx, hy = it.half[:2]
    a = _footprint(R_held, ctx.snap.objects[name].half_extents, axes)
    u, v = np.meshgrid(np.arange(-hx, hx + 1e-9, SPOT_GRID), np.arange(-hy, hy + 1e-9, SPOT_GRID))
    uv = np.column_stack([u.ravel(), v.ravel()])
    if spec.kind in ROUND_CONTAINERS:   # every footprint corner inside the inner circle
        corners = np.abs(uv) + a
        wall = spec.resolved_size[0] - 0.01 - np.linalg.norm(corners, axis=1)
    else:
        wall = np.min([hx, hy] - (np.abs(uv) + a), axis=1)
    if spec.kind == "drawer":            # clear of the cabinet's front, the hand too
        C = ctx.world.link_pose(container, "cabinet").GetAsMatrix4()
        front = -spec.resolved_size[0] / 2
        x_cab = (C[:3, :3].T @ ((centre - C[:3, 3])[:, None] + axes @ uv.T))[0]
        wall = np.minimum(wall, front - (x_cab + max(a[0], HAND_HALF_DEPTH)))
    if inside:
        gaps = np.min([np.max(np.abs(uv - axes.T @ (o.position - centre)) - (a + _footprint(o.pose[:3, :3], o.half_extents, axes)),
                              axis=1) for o in inside], axis=0)
        score = np.minimum(gaps, wall + 0.01)
    else:
        later = any(act.name == "put-in" and act.args[1] == container for act in ctx.rest)
        score = wall.copy()
        if later:   # room for one more like it: max over q of min(gap(p, q), wall(q))
            gap = np.max(np.abs(uv[:, None] - uv[None]) - 2 * a, axis=2)
            room = np.max(np.minimum(gap, wall[None]), axis=1)
            score = np.minimum(wall + 0.01, room)
    # ties: nearer the interior's centre, then nearer the robot's base
    score = score - 1e-2 * np.linalg.norm(uv, axis=1) - 1e-3 * np.linalg.norm(centre[:2] + (axes[:2] @ uv.T).T, axis=1)
    best = int(np.argmax(score))
    if wall[best] < -0.005:
        raise MotionFailure("ik_infeasible", f"put-in: {name} does not fit into {container}'s open interior")
    return centre[:2] + axes[:2] @ uv[best], floor


def _put_in(ctx: Context, args) -> list[Segment]:
    """Release the held object low in a free spot of the container's interior (`_free_spot`),
    turned to the container's axes (in a drawer: fingers along the cabinet's front)."""
    name, container = args
    t = ctx.snap.objects[container]
    spec = ctx.scene.object(container)
    if spec.kind == "rack":  # two pockets side by side along the rack's y: aim at the nearer one
        xy = t.position[:2]
        inner = spec.resolved_size[0]
        axis = t.pose[:2, 1]
        offset = (inner + 0.008) / 2 * axis
        xy = min((xy + offset, xy - offset), key=lambda p: np.linalg.norm(p - ctx.ee[:2, 3]))
        return _release_over(ctx, name, xy, _bottom(t) + 0.012, None)
    held = ctx.snap.objects[name]
    if spec.kind == "drawer":
        y = ctx.world.link_pose(container, "cabinet").rotation().matrix()[:2, 1]
        R = ctx.kin.top_down(float(np.arctan2(y[1], y[0])), symmetry=np.pi).matrix()
    else:   # yaw as the container's (a round one: as the first object inside)
        inside = _inside(ctx, container, name) if spec.kind in ROUND_CONTAINERS else []
        R = ctx.release_rotation(held, ctx.snap.objects[inside[0]] if inside else t).matrix()
    turn = R @ ctx.ee[:3, :3].T
    xy, floor = _free_spot(ctx, name, container, turn @ held.pose[:3, :3])
    off = xy - t.position[:2]
    if spec.kind != "drawer" and abs(held.half_extents[0] - held.half_extents[1]) < 0.005 and np.linalg.norm(off) > 0.01:
        # square: fingers across the way to the wall (they open towards neither the wall nor a neighbour)
        R = min((R, _rz(np.pi / 2) @ R), key=lambda M: abs(M[:2, 1] @ off))
        turn = R @ ctx.ee[:3, :3].T
    grasp_xy = xy - (turn @ (held.position - ctx.ee[:3, 3]))[:2]   # where the hand lets go (as _release_over)
    # as low as the hand fits (a tray narrower than the hand: it lets go above the walls)
    z = floor + ctx.hang(name) + ctx.config.release_gap
    drops = np.arange(0.0, PUT_IN_MAX_DROP + 1e-9, 0.01)
    free = ctx.motion.reachable([ctx.kp([*grasp_xy, z + d], R, False) for d in drops])
    drop = next((d for d, ok in zip(drops, free) if ok), 0.0)
    return _release_over(ctx, name, xy, floor, None, extra_drop=drop, R=R)


def _box_gap(snap: WorldSnapshot, points: np.ndarray, exclude=()) -> np.ndarray:
    """(N,) least horizontal distance from each set of `points` (N, M, 2) to any object's box
    (along the box's horizontal axes), objects in `exclude` ignored."""
    gap = np.full(points.shape[0], np.inf)
    for n, o in snap.objects.items():
        if n not in exclude:
            local = np.abs((points - o.position[:2]) @ o.pose[:2, :2]) - o.half_extents[:2]
            gap = np.minimum(gap, np.linalg.norm(np.maximum(local, 0.0), axis=2).min(axis=1))
    return gap


PLACE_REGION = ((0.25, 0.70), (-0.42, 0.42))   # m: where place looks for a free spot on the table
PLACE_REACH = (0.34, 0.66)                      # m from the base (top-down reach)
PLACE_CLEARANCE = 0.04                          # m between the placed footprint and any other's box (open fingers fit)


def _place(ctx: Context, args) -> list[Segment]:
    """Put the held object down on the table, turned as it is held, at the spot of a grid over
    PLACE_REGION whose footprint is farthest (up to 5 cm more than PLACE_CLEARANCE) from every
    other object's box; ties: nearer the middle of the reach."""
    (name,) = args
    held = ctx.snap.objects[name]
    (x0, x1), (y0, y1) = PLACE_REGION
    g = np.stack(np.meshgrid(np.arange(x0, x1, 0.01), np.arange(y0, y1, 0.01)), -1).reshape(-1, 2)
    g = g[(np.hypot(*g.T) >= PLACE_REACH[0]) & (np.hypot(*g.T) <= PLACE_REACH[1])]
    s = np.linspace(-1.0, 1.0, 5)
    offsets = np.stack(np.meshgrid(s, s), -1).reshape(-1, 2) * held.half_extents[:2] @ held.pose[:2, :2].T
    gap = _box_gap(ctx.snap, g[:, None, :] + offsets[None], exclude=(name,))
    score = np.minimum(gap, PLACE_CLEARANCE + 0.05) - 0.01 * np.abs(np.hypot(*g.T) - 0.5)
    r = float(np.linalg.norm(held.half_extents[:2]))
    for c, rc in opening_room(ctx.scene):   # a drawer's way out only when nothing else is free
        score -= 1.0 * (np.linalg.norm(g - c, axis=1) < rc + r)
    best = int(np.argmax(score))
    if gap[best] < PLACE_CLEARANCE:
        raise MotionFailure("no_path", f"no free spot on the table to place {name}")
    return _release_over(ctx, name, g[best], ctx.table, None)


def _lift(ctx: Context, args) -> list[Segment]:
    name, marker = args
    m = ctx.snap.objects[marker]
    z = max(float(ctx.ee[2, 3]), ctx.table + ctx.config.carry_height + ctx.hang(name))
    return [Segment(ctx.kp([m.position[0], m.position[1], z], ctx.ee[:3, :3], False), linear=False, must_hold=name)]


HAND_HALF = (0.11, 0.04)   # m: half the hand's footprint along and across the finger axis


def _hand_crowding(ctx: Context, xy, finger_yaw: float, below: float) -> tuple[int, float]:
    """How crowded a top-down hand over `xy` with its finger axis along `finger_yaw` is by the
    objects whose top is at or above `below` (lower ones pass under the palm): the points of its
    footprint within 1 cm of their boxes, then minus the least gap (lower is clearer)."""
    low = tuple(n for n, o in ctx.snap.objects.items() if _top(o) < below)
    s = np.linspace(-1.0, 1.0, 9)
    hand = np.stack(np.meshgrid(s * HAND_HALF[0], s * HAND_HALF[1]), -1).reshape(-1, 2)
    gap = _box_gap(ctx.snap, (np.asarray(xy)[:2] + hand @ _rz(finger_yaw)[:2, :2].T)[:, None], exclude=low)
    return int((gap < 0.01).sum()), -float(gap.min())


def _push(ctx: Context, args) -> list[Segment]:
    (name,) = args
    b = ctx.snap.objects[name]
    c = ctx.config
    x, y = b.position[:2]
    # the hand turned about the vertical (12 yaws) to stay clearest of the neighbours that reach up
    # to the palm (4 cm above the cap)
    best = min(np.arange(12) * np.pi / 12, key=lambda yaw: _hand_crowding(ctx, b.position[:2], yaw, _top(b) + 0.04))
    R = ctx.kin.top_down(best, symmetry=np.pi)
    top = _top(b)
    travel = _button_travel(ctx, name)
    press = np.array([x, y, top - travel - 0.004 + c.fingertip])
    return [
        Segment(ctx.kp([x, y, top + c.approach], R, False), linear=False),
        Segment(ctx.kp(press, R, False), linear=True),
        Segment(ctx.kp([x, y, top + c.approach], R, False), linear=True),
    ]


def _button_travel(ctx: Context, name: str) -> float:
    """How far the cap still is above its pressed position."""
    travel = float(ctx.scene.object(name).resolved_size[1])
    return travel * (1.0 - float(ctx.snap.objects[name].joint or 0.0))


def _slide_on(ctx: Context, args) -> list[Segment]:
    name, pad = args
    o, t = ctx.snap.objects[name], ctx.snap.objects[pad]
    c = ctx.config
    d = t.position[:2] - o.position[:2]
    dist = float(np.linalg.norm(d))
    u = d / max(dist, 1e-9)
    # extent of the object's footprint along u
    Rxy = o.pose[:2, :2]
    reach = float(np.abs(Rxy.T @ u) @ o.half_extents[:2])
    finger_yaw = float(np.arctan2(u[1], u[0])) + np.pi / 2   # fingers side by side across the push
    R = ctx.kin.top_down(finger_yaw, symmetry=np.pi)
    z = ctx.table + 0.012 + c.fingertip
    start = o.position[:2] - u * (reach + 0.035)
    end = t.position[:2] - u * (reach + 0.012)
    return [
        Segment(ctx.kp([start[0], start[1], z + c.approach], R, False), linear=False),
        Segment(ctx.kp([start[0], start[1], z], R, False), linear=True),
        Segment(ctx.kp([end[0], end[1], z], R, False), linear=True),
        Segment(ctx.kp([end[0], end[1], z + c.approach], R, False), linear=True),
    ]


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# Where the gripper takes a handled fixture, in the frame of its moving link: (point, finger axis).
def _tap_handle(spec) -> tuple[np.ndarray, np.ndarray]:
    lever = spec.resolved_size[1]
    return np.array([0.0, 0.75 * lever, 0.008]), np.array([1.0, 0.0, 0.0])   # across the lever


def _drawer_handle(spec) -> tuple[np.ndarray, np.ndarray]:
    depth, _, height = spec.resolved_size
    zh = (height - 0.02) / 2                       # the bar's centre (sim.objects._drawer)
    return np.array([-depth / 2 - 0.04, 0.0, zh + 0.012]), np.array([0.0, 1.0, 0.0])  # across the bar


HANDLES = {"tap": ("lever", _tap_handle), "drawer": ("drawer", _drawer_handle)}
"""Handled fixtures: moving link and grasp point / finger axis on it."""

TURN_TARGET = 0.85      # normalised joint a turn-on / open-drawer drives to (open holds from 0.5)


def _handle_grasp(ctx: Context, name: str, extra_yaw: float = 0.0) -> tuple[np.ndarray, RotationMatrix]:
    """(grasp point, hand rotation) on `name`'s handle; `extra_yaw` is a rotation about the
    vertical still to come (turn-on): the hand yaw half-way through it is the one nearest home."""
    spec = ctx.scene.object(name)
    link, handle = HANDLES[spec.kind]
    X = ctx.world.link_pose(name, link).GetAsMatrix4()
    p_L, axis_L = handle(spec)
    p = X[:3, :3] @ p_L + X[:3, 3]
    axis = X[:3, :3] @ axis_L
    yaw = float(np.arctan2(axis[1], axis[0]))
    mid = ctx.kin.top_down(yaw + extra_yaw / 2, symmetry=np.pi).matrix()
    return p, RotationMatrix(_rz(-extra_yaw / 2) @ mid)


def _turn_angle(ctx: Context, name: str) -> float:
    a = ctx.scene.object(name).model().articulation
    now = float(ctx.snap.objects[name].joint or 0.0)
    return max(0.0, TURN_TARGET - now) * (a.open - a.closed)


def _grasp(ctx: Context, args) -> list[Segment]:
    (name,) = args
    c = ctx.config
    spec = ctx.scene.object(name)
    if spec.kind not in HANDLES:
        raise MotionFailure("unsupported", f"grasp: {name} ({spec.kind}) has no handle")
    turn = _turn_angle(ctx, name) if spec.kind == "tap" else 0.0
    p, R = _handle_grasp(ctx, name, turn)
    if spec.kind == "tap" and turn > 0:
        # the hand turned half a turn about the vertical takes the lever too; the one whose whole turn
        # (from the IK branch the descent reaches) is followable, first the one nearest home (a retry
        # after a failed turn: the other first)
        flipped = RotationMatrix(_rz(np.pi) @ R.matrix())
        options = [R, flipped] if ctx.attempt_of(Action("turn-on", (name,))) % 2 == 0 else [flipped, R]
        R = next((Rg for Rg in options if _turn_followable(ctx, name, p, Rg, turn)), options[0])
    return [
        Segment(ctx.kp(p + [0, 0, c.approach], R, True), linear=False),
        Segment(ctx.kp(p, R, True), linear=True),
        Segment(ctx.kp(p, R, False), linear=True, must_hold=name),
    ]


def _release_up(ctx: Context, p, R) -> list[Segment]:
    return [Segment(ctx.kp(p, R, True), linear=True, must_release=True),
            Segment(ctx.kp(p + [0, 0, ctx.config.approach], R, True), linear=True)]


def _turn_poses(axis, p0, R0, turn: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The grasp frame's poses carrying the lever around the tap's vertical axis, at most 20 degrees apart."""
    n = max(1, int(np.ceil(turn / np.radians(20))))
    return [(axis + _rz(turn * k / n) @ (p0 - axis), _rz(turn * k / n) @ R0) for k in range(1, n + 1)]


def _turn_followable(ctx: Context, name: str, p, R: RotationMatrix, turn: float) -> bool:
    """Whether the arm reaches the grasp (from above, as the descent does) and follows the whole turn
    every 5 degrees without a jump to another IK branch."""
    c = ctx.config
    q = ctx.kin.solve(p + [0, 0, c.approach], R, q_seed=ctx.world.q(), q_nominal=ctx.world.q())
    if q is None:
        return False
    axis = ctx.world.link_pose(name, "lever").translation()
    n = max(1, int(np.ceil(turn / np.radians(5))))
    ladder = [(p + [0, 0, c.approach * (1 - s)], R) for s in (0.5, 1.0)]
    ladder += [(axis + _rz(turn * k / n) @ (p - axis), RotationMatrix(_rz(turn * k / n) @ R.matrix())) for k in range(1, n + 1)]
    path = ctx.kin.path(q, ladder)
    return path is not None and np.abs(np.diff([q] + path, axis=0)).max() < c.motion.max_joint_jump / 2


def _turn_on(ctx: Context, args) -> list[Segment]:
    """Carry the grasp point around the tap's vertical axis in steps of at most 20 degrees."""
    (name,) = args
    turn = _turn_angle(ctx, name)
    axis = ctx.world.link_pose(name, "lever").translation()
    p0 = ctx.ee[:3, 3]
    R0 = ctx.ee[:3, :3]
    poses = _turn_poses(axis, p0, R0, turn)
    out = [Segment(ctx.kp(p, R, False), linear=True, must_hold=name) for p, R in poses]
    return out + _release_up(ctx, *poses[-1])


def _open_drawer(ctx: Context, args) -> list[Segment]:
    """Pull the handle along the drawer's opening axis to TURN_TARGET of its travel, let go."""
    (name,) = args
    spec = ctx.scene.object(name)
    a = spec.model().articulation
    X = ctx.world.link_pose(name, a.child).GetAsMatrix4()
    direction = X[:3, :3] @ np.asarray(a.axis)
    pull = _turn_angle(ctx, name)
    p = ctx.ee[:3, 3] + direction * pull
    R = ctx.ee[:3, :3]
    return [Segment(ctx.kp(p, R, False), linear=True, must_hold=name)] + _release_up(ctx, p, R)


GENERATORS: dict[str, Generator] = {
    "pick": _pick, "pick-from": _pick, "place": _place, "put-on": _put_on, "put-in": _put_in,
    "lift": _lift, "push": _push, "slide-on": _slide_on, "screw-in": _put_on,
    "grasp": _grasp, "turn-on": _turn_on, "open-drawer": _open_drawer, "pour": _pour, "sweep": _sweep,
}
"""Keypoint generator of every action of the tabletop domain (screw-in places the lid on the jar:
no thread model); an action without one fails as `unsupported`."""


def supports(plan: list[Action]) -> list[Action]:
    """The actions of `plan` that the expert cannot execute (empty: the expert accepts the plan)."""
    return [a for a in plan if a.name not in GENERATORS]


class Expert:
    """Executes symbolic plans in `world` and records annotated observations (`record=True`)."""

    def __init__(self, world, atoms: list[Atom] | None = None, config: ExpertConfig = ExpertConfig(),
                 seed: int = 0, record: bool = True):
        self.world = world
        self.config = config
        self.rng = np.random.default_rng([seed, 1])
        self.motion = MotionPlanner(world, config.motion, seed=seed)
        self.atoms = atoms
        self.record = record and world.cameras is not None
        self.failures: dict[str, int] = {}
        """How often each action (its PDDL text) failed in this world: a retry varies its keypoints."""

    def _observe(self, trace: Trace, action: int, keypoint: int | None, is_keypoint: bool) -> None:
        if not self.record:
            return
        obs = self.world.observe()
        snap = self.world.snapshot()
        state = state_vector(snap, candidates=self.atoms)
        objects = [snap.objects[o.name] for o in self.world.scene.objects]
        trace.steps.append([obs, state, action, keypoint, is_keypoint, np.stack([o.pose for o in objects]),
                            np.stack([o.half_extents for o in objects])])

    def _retrace(self, configurations: list[np.ndarray]) -> None:
        """Move back through `configurations` (newest last) to the first, in joint space."""
        path = [self.world.q()]
        for q in reversed(configurations):
            if np.abs(q - path[-1]).max() > 1e-4:
                path.append(q)
        if len(path) == 1:
            return
        times, qs = self.motion.timing(path)
        self.world.follow(times, qs)
        self.world.step(float(times[-1]) + self.config.motion.settle)

    def _execute_action(self, trace: Trace, a: int, action: Action, rest: list[Action]) -> None:
        ctx = Context(self, rest, attempt=self.failures.get(str(action), 0))
        segments = GENERATORS[action.name](ctx, action.args)
        reached = []   # the arm's configuration after each keypoint of this action
        for seg in segments:
            k = len(trace.keypoints)
            trace.keypoints.append(seg.keypoint)
            trace.keypoint_actions.append(a)
            trace.keypoint_linear.append(seg.linear)
            try:
                self.motion.move_to_keypoint(seg.keypoint, seg.linear, samples=self.config.samples if self.record else 0,
                                             on_sample=lambda a=a, k=k: self._observe(trace, a, k, False))
            except MotionFailure:
                if seg.optional:
                    trace.keypoints.pop()
                    trace.keypoint_actions.pop()
                    trace.keypoint_linear.pop()
                    continue
                if seg.undo is not None and seg.undo < len(reached):
                    self._retrace(reached[seg.undo:])
                raise
            reached.append(self.world.q())
            held = self.world.snapshot().held
            if seg.must_hold is not None and seg.must_hold not in held:
                raise MotionFailure("slipped", f"{action}: {seg.must_hold} is not held at keypoint {k}")
            if seg.must_release and held:
                raise MotionFailure("slipped", f"{action}: {', '.join(sorted(held))} still held after release")
            self._observe(trace, a, None, True)

    def execute(self, plan: list[Action], then: Sequence[Action] = ()) -> Trace:
        """Run every action of `plan`; MotionFailure (with its cause) when one goes wrong. `then`
        are the actions that will follow it (a plan executed one action at a time: put-in leaves
        room when a later action puts a second object into the same container)."""
        missing = supports(plan)
        if missing:
            raise MotionFailure("unsupported", f"the expert has no keypoints for {', '.join(map(str, missing))}")
        trace = Trace()
        self._observe(trace, 0, None, True)
        for a, action in enumerate(plan):
            try:
                self._execute_action(trace, a, action, list(plan[a + 1:]) + list(then))
            except MotionFailure:
                self.failures[str(action)] = self.failures.get(str(action), 0) + 1
                raise
        # resolve: a keypoint observation points at the keypoint after it
        arrivals = 0
        last = len(trace.keypoints) - 1
        for step in trace.steps:
            if step[3] is None:
                nxt = min(arrivals, last)
                step[3] = nxt
                step[2] = trace.keypoint_actions[nxt]
                arrivals += 1
        trace.steps = [tuple(s) for s in trace.steps]
        return trace
