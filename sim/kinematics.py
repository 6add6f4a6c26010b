"""Small Panda kinematics helper: forward kinematics, inverse kinematics and a scripted pick.

IK uses Drake's `InverseKinematics` on a Panda-only plant (about 2 ms a solve): position of the
grasp frame (0.105 m along panda_hand z, between the fingertips), optional orientation, a quadratic
cost toward a nominal posture, fingers fixed. The full motion planner comes in a later issue.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.solvers import Solve

from sim.scene import HOME_Q

if TYPE_CHECKING:
    from sim.world import World

EE_FRAME = "panda_grasptarget"


class PandaKinematics:
    """FK / IK of the Panda welded at (0, 0, `base_height`)."""

    def __init__(self, urdf, base_height: float = 0.0):
        self.plant = MultibodyPlant(0.0)
        Parser(self.plant).AddModels(str(urdf))
        self.plant.WeldFrames(self.plant.world_frame(), self.plant.GetFrameByName("panda_link0"),
                              RigidTransform([0, 0, base_height]))
        self.plant.Finalize()
        self.context = self.plant.CreateDefaultContext()
        self.ee = self.plant.GetFrameByName(EE_FRAME)
        self.lower = self.plant.GetPositionLowerLimits()[:7]
        self.upper = self.plant.GetPositionUpperLimits()[:7]

    def forward(self, q, fingers: float = 0.04) -> RigidTransform:
        self.plant.SetPositions(self.context, np.concatenate([q, [fingers, fingers]]))
        return self.ee.CalcPoseInWorld(self.context)

    def solve(self, p_W, R_WG: RotationMatrix | None = None, q_seed=HOME_Q, q_nominal=HOME_Q,
              position_tol: float = 1e-3, angle_tol: float = 0.01) -> np.ndarray | None:
        """Arm angles (7,) placing the grasp frame at `p_W` (and orientation `R_WG`), or None."""
        ik = InverseKinematics(self.plant, with_joint_limits=True)
        q = ik.q()
        p = np.asarray(p_W, float)
        ik.AddPositionConstraint(self.ee, np.zeros(3), self.plant.world_frame(), p - position_tol, p + position_tol)
        if R_WG is not None:
            ik.AddOrientationConstraint(self.plant.world_frame(), R_WG, self.ee, RotationMatrix(), angle_tol)
        prog = ik.get_mutable_prog()
        prog.AddBoundingBoxConstraint(0.04, 0.04, q[7:])
        prog.AddQuadraticErrorCost(np.eye(7), np.asarray(q_nominal, float), q[:7])
        seed = np.concatenate([np.asarray(q_seed, float), [0.04, 0.04]])
        result = Solve(prog, seed)
        return result.GetSolution(q)[:7] if result.is_success() else None

    def top_down(self, yaw: float, symmetry: float = np.pi / 2) -> RotationMatrix:
        """Gripper pointing down, fingers closing along world direction `yaw` + k * `symmetry`
        (pi/2 for a square block, pi for a bar), k chosen nearest to the home posture's hand yaw
        so that the wrist does not wind up."""
        home = self.forward(HOME_Q).rotation().matrix()
        home_yaw = np.arctan2(home[1, 1], home[0, 1])  # direction of the finger axis (hand y)
        candidates = yaw + np.arange(int(round(2 * np.pi / symmetry))) * symmetry
        best = candidates[np.argmin(np.abs(np.angle(np.exp(1j * (candidates - home_yaw)))))]
        # columns: x, y (finger axis), z (down)
        y = np.array([np.cos(best), np.sin(best), 0.0])
        z = np.array([0.0, 0.0, -1.0])
        return RotationMatrix(np.column_stack([np.cross(y, z), y, z]))

    def path(self, q_start, poses: list[tuple[np.ndarray, RotationMatrix]]) -> list[np.ndarray] | None:
        """IK for each (position, rotation), each seeded by the previous solution."""
        out, seed = [], np.asarray(q_start, float)
        for p, R in poses:
            q = self.solve(p, R, q_seed=seed, q_nominal=seed)
            if q is None:
                return None
            out.append(q)
            seed = q
        return out


def scripted_pick(world: "World", name: str, lift: float = 0.15, kin: PandaKinematics | None = None,
                  grasp_depth: float = 0.5, speed: float = 0.25) -> bool:
    """Top-down pick of movable object `name` and lift by `lift` metres, with IK keyframes.

    Approach 10 cm above, descend to `grasp_depth` of the object's height (from its top, clamped
    to the finger's usable length), close across the object's narrower side, lift. Returns whether the IK found every keyframe
    (not whether the grasp held: check `world.snapshot().held`).
    """
    kin = kin or PandaKinematics(world.urdf, world.scene.table_height)
    snap = world.snapshot()
    obj = snap.objects[name]
    X = obj.pose
    top = X[2, 3] + obj.half_extents[2]
    depth = min(grasp_depth * 2 * obj.half_extents[2], 0.035)
    yaw = float(np.arctan2(X[1, 0], X[0, 0]))
    hx, hy = obj.half_extents[:2]
    if abs(hx - hy) < 0.005:
        R = kin.top_down(yaw)
    else:  # close across the narrower side
        R = kin.top_down(yaw if hx < hy else yaw + np.pi / 2, symmetry=np.pi)
    above = np.array([X[0, 3], X[1, 3], top + 0.10])
    grasp = np.array([X[0, 3], X[1, 3], top - depth])
    q0 = world.q()
    approach = kin.solve(above, R, q_seed=q0)
    if approach is None:
        return False
    down = kin.path(approach, [(above + (grasp - above) * s, R) for s in (0.5, 1.0)])
    up = kin.path(down[-1], [(grasp + [0, 0, lift], R)]) if down else None
    if up is None:
        return False
    d_approach = max(1.0, np.linalg.norm(world.ee_pose().translation() - above) / speed)
    world.move_to(approach, duration=d_approach, gripper=0.08)
    world.follow([0.5, 1.0], down)
    world.step(1.2)
    world.set_gripper(0.0, duration=0.6)
    world.move_to(up[0], duration=max(1.0, lift / speed * 1.5), settle=0.3)
    return True
