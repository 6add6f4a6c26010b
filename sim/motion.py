"""Move to keypoint: inverse kinematics, collision-free joint paths and their execution in physics.

`MotionPlanner(world)` is the service the expert and the learned policy share::

    planner = MotionPlanner(world, seed=0)
    planner.move_to_keypoint(Keypoint(p, quat, gripper_open=False))   # raises MotionFailure

Two kinds of motion reach a keypoint:

- *transit* (long moves): IK for the keypoint pose (Drake `InverseKinematics` via
  `sim.kinematics.PandaKinematics`, restarts from random seeds until the goal is collision-free),
  then a collision-free joint path: the straight joint segment if free, else RRT-Connect on
  `pydrake.planning.SceneGraphCollisionChecker` over a model of the Panda and the obstacles, then
  random shortcutting. The obstacles are every object at its current pose (a held object rides on
  the hand as its bounding box): the simulator's, for the privileged expert, or with `perception`
  what the cameras see (`sim.obstacles.perceive`: depth only, the held object from the points in the
  hand), for the learned policy;
- *linear* (approach, contact and retreat moves, short): the grasp frame follows a straight line
  (positions interpolated, rotations slerped) by IK every `linear_step` metres (and every
  `linear_angle_step` radians of hand rotation) seeded by the last
  solution (a step that finds no solution near the last or jumps to another IK branch is retried
  in eight sub-steps); not collision-checked (these moves touch what they manipulate).

Time parameterisation: every segment lasts as long as its largest joint displacement needs at
`max_joint_speed` (with a 1.5x factor for acceleration, at least `min_segment` s); the path is
densified to `max_segment_rad` and tracked by the World's controller as a shape-preserving cubic.
A gripper change (the keypoint's `gripper_open` differs from the command) happens on arrival.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np
from pydrake.geometry import Box, CollisionFilterDeclaration, GeometrySet, RenderLabel
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.planning import LinearDistanceAndInterpolationProvider, RobotDiagramBuilder, SceneGraphCollisionChecker

from sim import objects as lib
from sim.keypoint import Keypoint, quaternion_to_matrix
from sim.kinematics import PandaKinematics
from sim.scene import GRIPPER_MAX, HOME_Q

if TYPE_CHECKING:
    from sim.obstacles import PerceptionConfig

FAILURE_CAUSES = ("ik_infeasible", "no_path", "slipped", "success_false", "no_plan", "unsupported", "error")
"""Why an expert episode fails; `sim.generate` counts failures by these names."""


class MotionFailure(RuntimeError):
    """A keypoint cannot be reached (or an action went wrong); `cause` is one of FAILURE_CAUSES."""

    def __init__(self, cause: str, message: str):
        if cause not in FAILURE_CAUSES:
            raise ValueError(f"unknown failure cause {cause!r}")
        super().__init__(f"{cause}: {message}")
        self.cause = cause


@dataclass(frozen=True)
class MotionConfig:
    max_joint_speed: float = 1.2       # rad/s for transit moves
    linear_speed: float = 0.12         # m/s of the grasp frame on linear moves
    linear_step: float = 0.015         # m between IK solutions on linear moves
    linear_angle_step: float = 0.1     # rad of hand rotation between IK solutions on linear moves
    linear_threshold: float = 0.16     # m: `move_to_keypoint(linear=None)` moves shorter than this linearly
    min_segment: float = 0.25          # s
    max_segment_rad: float = 0.12      # densify paths so the tracked cubic stays near the checked line
    edge_step: float = 0.02            # rad between collision checks along an edge
    env_padding: float = 0.005         # m of clearance to the environment
    held_contact: float = 0.012        # m a held thing (and the palm) may reach into what the cameras see
    rrt_iterations: int = 4000
    rrt_step: float = 0.3              # rad of RRT extension
    shortcut_iterations: int = 80
    ik_restarts: int = 8
    max_joint_jump: float = 0.6        # rad between consecutive IK solutions on a linear move
    gripper_close: float = 0.0         # commanded opening when closed (squeezes)
    gripper_time: float = 0.6          # s to open or close
    settle: float = 0.15               # s after each keypoint

    def __post_init__(self):
        for k in ("max_joint_speed", "linear_speed", "linear_step", "linear_angle_step", "min_segment", "max_segment_rad", "edge_step",
                  "rrt_step", "gripper_time"):
            if not getattr(self, k) > 0:
                raise ValueError(f"MotionConfig.{k} must be > 0, got {getattr(self, k)}")


Sampler = Callable[[], None]


class MotionPlanner:
    """IK + collision-free paths for `world`'s Panda, executed in `world` (see the module doc)."""

    def __init__(self, world, config: MotionConfig = MotionConfig(), seed: int = 0,
                 perception: "PerceptionConfig | None" = None):
        self.world = world
        self.config = config
        self.perception = perception
        """None: plan around the simulator's objects (privileged: the expert); else around what
        the cameras see (`sim.obstacles`), as the learned policy does."""
        self.last_obstacles = None
        self.rng = np.random.default_rng(seed)
        self.kin = PandaKinematics(world.urdf, world.scene.table_height)
        self.lower, self.upper = self.kin.lower, self.kin.upper

    # --- state ---------------------------------------------------------------------------------
    def gripper_open(self) -> bool:
        """Whether the gripper is commanded open."""
        return self.world.commanded[1] > GRIPPER_MAX / 2

    def current_keypoint(self) -> Keypoint:
        return Keypoint.from_matrix(self.world.ee_pose().GetAsMatrix4(), self.gripper_open())

    # --- collision model -------------------------------------------------------------------------
    def _checker(self, exclude: tuple[str, ...] = ()):
        """A checker over the Panda, the table and the obstacles (the simulator's objects but those in
        `exclude`, or what the cameras see with `perception`); a held object is a box on the hand.
        Returns (checker, q template, arm position indices)."""
        world = self.world
        b = RobotDiagramBuilder(time_step=0.0)
        plant = b.plant()
        panda = b.parser().AddModels(str(world.urdf))[0]
        th = world.scene.table_height
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0", panda), RigidTransform([0, 0, th]))
        contact = lib.ContactParams()
        lib.add_object(plant, "table", lib.table_model(), kind="table", color=lib.TABLE_COLOR,
                       X_WB=RigidTransform([0, 0, th]), welded=True, label=RenderLabel(1), contact=contact,
                       hydroelastic=False)
        if self.perception is None:
            joints, held = self._true_objects(plant, contact, exclude)
        else:
            joints, held = {}, self._seen_objects(plant)
        plant.Finalize()
        ids = []
        for index in plant.GetBodyIndices(panda):
            ids += plant.GetCollisionGeometriesForBody(plant.get_body(index))
        b.scene_graph().collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(ids)))
        diagram = b.Build()
        plant = diagram.plant()
        checker = SceneGraphCollisionChecker(
            model=diagram, robot_model_instances=[panda], edge_step_size=self.config.edge_step,
            env_collision_padding=self.config.env_padding, self_collision_padding=0.0,
            distance_and_interpolation_provider=LinearDistanceAndInterpolationProvider(plant))
        ctx = plant.CreateDefaultContext()
        w = world.gripper_opening() / 2
        plant.SetPositions(ctx, panda, np.concatenate([world.q(), [w, w]]))
        for joint, prismatic, value in joints.values():
            (joint.set_translation if prismatic else joint.set_angle)(ctx, value)
        template = plant.GetPositions(ctx).copy()
        arm = np.array([plant.GetJointByName(f"panda_joint{i}", panda).position_start() for i in range(1, 8)])
        hand = plant.GetBodyByName("panda_hand", panda)
        for X_HO, size in held:
            checker.AddCollisionShapeToBody("held", hand, Box(*size), RigidTransform(X_HO))
        if held and self.perception is not None:
            # what the hand holds, as the cameras saw it, may touch what it works on (a broom's head on the
            # table behind the debris, a block set down on another) by up to `held_contact`: the seen boxes
            # are a voxel coarse; the fingers and the arm keep their clearance
            table = plant.GetBodyByName("body", plant.GetModelInstanceByName("table"))
            for other in (plant.world_body(), table):
                checker.SetPaddingBetween(hand, other, -self.config.held_contact)
        return checker, template, arm

    def _true_objects(self, plant, contact, exclude: tuple[str, ...] = ()):
        """The simulator's objects at their poses, welded (privileged: the expert's model); returns
        ({name: (joint, prismatic, value)}, [(X_HO, box size)] of what is held)."""
        world, snap = self.world, self.world.snapshot()
        joints = {}
        for spec in world.scene.objects:
            if spec.name in snap.held or spec.name in exclude:
                continue
            added = lib.add_object(plant, spec.name, spec.model(), kind=spec.kind, color=spec.rgba,
                                   X_WB=world.object_pose(spec.name), welded=True, label=RenderLabel(2),
                                   contact=contact, hydroelastic=False)
            if added.joint is not None:
                a = spec.model().articulation
                joints[spec.name] = (added.joint, a.type == "prismatic", a.denormalise(snap.objects[spec.name].joint))
        held = []
        X_WH = world.plant.GetBodyByName("panda_hand", world.panda).EvalPoseInWorld(world.plant_context)
        for name in snap.held:
            o = snap.objects[name]
            held.append(((X_WH.inverse() @ RigidTransform(o.pose)).GetAsMatrix4(), 2 * o.half_extents * 0.9))
        return joints, held

    def _seen_objects(self, plant):
        """What the cameras see now (`sim.obstacles.perceive`), as welded boxes; returns the held box."""
        from pydrake.geometry import ProximityProperties
        from sim.obstacles import perceive, robot_surface
        world = self.world
        seen = perceive(world.observe(), robot_surface(str(world.urdf), world.scene.table_height,
                                                       self.perception.robot_spacing),
                        world.scene.table_height, self.perception)
        self.last_obstacles = seen
        for i, (centre, size) in enumerate(zip(seen.centres, seen.sizes)):
            plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(centre), Box(*size), f"seen{i}",
                                            ProximityProperties())
        return [] if seen.held is None else list(seen.held)

    # --- planning ------------------------------------------------------------------------------
    def solve_ik(self, keypoint: Keypoint, q_seed, q_nominal=HOME_Q, free: Callable | None = None) -> np.ndarray:
        """Arm angles reaching `keypoint` (collision-free per `free` when given); MotionFailure otherwise."""
        R = RotationMatrix(quaternion_to_matrix(keypoint.quaternion))
        seeds = [np.asarray(q_seed, float), np.asarray(HOME_Q, float)]
        seeds += [self.rng.uniform(self.lower, self.upper) for _ in range(self.config.ik_restarts)]
        found = False
        for seed in seeds:
            q = self.kin.solve(keypoint.position, R, q_seed=seed, q_nominal=q_nominal)
            if q is None:
                continue
            found = True
            if free is None or free(q):
                return q
        if found:
            raise MotionFailure("ik_infeasible", f"every IK solution for {np.round(keypoint.position, 3)} is in collision")
        raise MotionFailure("ik_infeasible", f"no IK solution for {np.round(keypoint.position, 3)}")

    def reachable(self, keypoints: list[Keypoint], exclude: tuple[str, ...] = ()) -> list[bool]:
        """Whether each keypoint has a collision-free IK solution in the world as it is now (the
        objects named in `exclude` left out: a grasp's own object, privileged model only)."""
        checker, template, arm = self._checker(exclude)

        def free(q):
            x = template.copy()
            x[arm] = q
            return checker.CheckConfigCollisionFree(x)

        out = []
        for kp in keypoints:
            try:
                self.solve_ik(kp, self.world.q(), q_nominal=self.world.q(), free=free)
                out.append(True)
            except MotionFailure:
                out.append(False)
        return out

    def plan_transit(self, keypoint: Keypoint | None, q_goal=None) -> list[np.ndarray]:
        """Collision-free joint path (list of (7,)) from the current configuration to `keypoint` (or to the
        arm configuration `q_goal`, (7,), where given)."""
        checker, template, arm = self._checker()

        def full(q):
            x = template.copy()
            x[arm] = q
            return x

        q0 = self.world.q()
        start_free = checker.CheckConfigCollisionFree(full(q0))

        def free(q):
            return checker.CheckConfigCollisionFree(full(q))

        def edge(a, b):
            if start_free:
                return checker.CheckEdgeCollisionFree(full(a), full(b))
            # leaving a start in contact: check only the part of the edge away from the start
            n = max(2, int(np.ceil(np.abs(b - a).max() / self.config.edge_step)))
            for s in np.linspace(0, 1, n + 1)[1:]:
                q = a + s * (b - a)
                if np.abs(q - q0).max() > 0.15 and not free(q):
                    return False
            return True

        goal = self.solve_ik(keypoint, q0, q_nominal=q0, free=free) if q_goal is None else np.asarray(q_goal, float)
        if q_goal is not None and not free(goal):
            raise MotionFailure("ik_infeasible", f"configuration {np.round(goal, 2)} is in collision")
        if edge(q0, goal):
            return [q0, goal]
        path = self._rrt_connect(q0, goal, free, edge)
        if path is None:
            to = np.round(keypoint.position, 3) if keypoint is not None else f"configuration {np.round(goal, 2)}"
            raise MotionFailure("no_path", f"RRT-Connect found no path to {to} in {self.config.rrt_iterations} iterations")
        return self._shortcut(path, edge)

    def _rrt_connect(self, start, goal, free, edge):
        c = self.config
        trees = [([start], [-1]), ([goal], [-1])]
        for it in range(c.rrt_iterations):
            target = goal if it % 10 == 0 else self.rng.uniform(self.lower, self.upper)
            a, b = trees[it % 2], trees[(it + 1) % 2]
            new = self._extend(a, target, free, edge)
            if new is None:
                continue
            # connect b towards the new node greedily
            while True:
                reached = self._extend(b, a[0][new], free, edge)
                if reached is None:
                    break
                if np.allclose(b[0][reached], a[0][new]):
                    pa, pb = self._branch(a, new), self._branch(b, reached)
                    path = pa[::-1] + pb[1:]
                    return path if it % 2 == 0 else path[::-1]
        return None

    def _extend(self, tree, target, free, edge):
        nodes, parents = tree
        d = np.linalg.norm(np.asarray(nodes) - target, axis=1)
        i = int(np.argmin(d))
        step = target - nodes[i]
        if d[i] > self.config.rrt_step:
            step *= self.config.rrt_step / d[i]
        q = nodes[i] + step
        if not free(q) or not edge(nodes[i], q):
            return None
        nodes.append(q)
        parents.append(i)
        return len(nodes) - 1

    @staticmethod
    def _branch(tree, i):
        nodes, parents = tree
        out = []
        while i >= 0:
            out.append(nodes[i])
            i = parents[i]
        return out

    def _shortcut(self, path, edge):
        path = list(path)
        for _ in range(self.config.shortcut_iterations):
            if len(path) < 3:
                break
            i, j = sorted(self.rng.choice(len(path), 2, replace=False))
            if j - i > 1 and edge(path[i], path[j]):
                path = path[:i + 1] + path[j:]
        return path

    def plan_linear(self, keypoint: Keypoint) -> list[np.ndarray]:
        """Joint path moving the grasp frame along a straight line to `keypoint`."""
        X0 = self.world.ee_pose().GetAsMatrix4()
        p0, p1 = X0[:3, 3], keypoint.position
        R0, R1 = RotationMatrix(X0[:3, :3]), RotationMatrix(quaternion_to_matrix(keypoint.quaternion))
        turn = R0.InvertAndCompose(R1).ToAngleAxis().angle()
        n = max(1, int(np.ceil(np.linalg.norm(p1 - p0) / self.config.linear_step)),
                int(np.ceil(turn / self.config.linear_angle_step)))
        q = self.world.q()
        out = [q]

        def at(s, seed):
            R = RotationMatrix(R0.ToQuaternion().slerp(s, R1.ToQuaternion()))
            return self.kin.solve(p0 + s * (p1 - p0), R, q_seed=seed, q_nominal=seed)

        fractions = np.linspace(0, 1, n + 1)
        for s_prev, s in zip(fractions[:-1], fractions[1:]):
            nxt = at(s, q)
            if nxt is None or np.abs(nxt - q).max() > self.config.max_joint_jump:
                # no solution near the last one, or a jump to another IK branch: follow the step in
                # finer sub-steps, each seeded by the last
                for f in np.linspace(s_prev, s, 9)[1:]:
                    nxt = at(f, q)
                    if nxt is None:
                        raise MotionFailure("ik_infeasible", f"no IK solution along the line to {np.round(p1, 3)}")
                    if np.abs(nxt - q).max() > self.config.max_joint_jump / 4:
                        raise MotionFailure("ik_infeasible", f"the line to {np.round(p1, 3)} needs a joint jump")
                    out.append(nxt)
                    q = nxt
                continue
            out.append(nxt)
            q = nxt
        return out

    def timing(self, path: list[np.ndarray], linear: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(times from now (M,), configurations (M, 7)) of a densified path, excluding the start."""
        c = self.config
        dense = [path[0]]
        for a, b in zip(path[:-1], path[1:]):
            k = max(1, int(np.ceil(np.abs(b - a).max() / c.max_segment_rad)))
            dense += [a + (b - a) * s for s in np.linspace(0, 1, k + 1)[1:]]
        dense = np.array(dense)
        steps = np.abs(np.diff(dense, axis=0)).max(axis=1)
        if linear:
            X = [self.kin.forward(q).translation() for q in dense]
            dist = np.linalg.norm(np.diff(X, axis=0), axis=1)
            durations = np.maximum(dist / c.linear_speed, steps / c.max_joint_speed)
        else:
            durations = steps / c.max_joint_speed
        total = max(c.min_segment, 1.5 * float(durations.sum()))
        weights = durations / durations.sum() if durations.sum() > 0 else np.full(len(durations), 1 / len(durations))
        times = np.cumsum(weights * total)
        keep = np.concatenate([[True], np.diff(times) > 1e-4])
        return times[keep], dense[1:][keep]

    # --- execution -----------------------------------------------------------------------------
    def move_to_configuration(self, q) -> None:
        """Move the arm to configuration `q` (7,) along a collision-free path, the gripper as it is
        (MotionFailure where there is none)."""
        times, qs = self.timing(self.plan_transit(None, q), False)
        self.world.follow(times, qs)
        self.world.step(float(times[-1]) + self.config.settle)

    def move_to_keypoint(self, keypoint: Keypoint, linear: bool | None = None, samples: int = 0,
                         on_sample: Sampler | None = None) -> None:
        """Reach `keypoint` in the world (and set the gripper); `on_sample()` is called `samples`
        times at even intervals on the way (intermediate observations). MotionFailure when the
        keypoint cannot be reached."""
        if linear is None:
            linear = np.linalg.norm(keypoint.position - self.world.ee_pose().translation()) < self.config.linear_threshold
        c = self.config
        world = self.world
        gripper_change = keypoint.gripper_open != self.gripper_open()
        dist = np.linalg.norm(keypoint.position - world.ee_pose().translation())
        segments = []  # (duration, start-callable)
        if dist > 1e-3 or not gripper_change:
            path = self.plan_linear(keypoint) if linear else self.plan_transit(keypoint)
            times, qs = self.timing(path, linear)
            segments.append((float(times[-1]), lambda t=times, q=qs: world.follow(t, q)))
        if gripper_change:
            width = GRIPPER_MAX if keypoint.gripper_open else c.gripper_close
            segments.append((c.gripper_time, lambda w=width: world.set_arm_command(None, w)))
        total = sum(d for d, _ in segments)
        sample_times = [total * (k + 1) / (samples + 1) for k in range(samples)]
        elapsed = 0.0
        for duration, start in segments:
            start()
            end = elapsed + duration
            for ts in [t for t in sample_times if elapsed < t <= end]:
                world.step(ts - elapsed)
                elapsed = ts
                if on_sample is not None:
                    on_sample()
            world.step(end - elapsed)
            elapsed = end
        world.step(c.settle)
