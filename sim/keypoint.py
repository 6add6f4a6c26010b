"""`Keypoint`: an end-effector target (pose + gripper state), the unit of the expert and the policy.

A keypoint is where the grasp frame (`panda_grasptarget`, between the fingertips) should be, as a
world position and a unit quaternion (w, x, y, z), and whether the gripper is open there. The
expert's keypoint generators produce them (`sim.expert`), `sim.motion.MotionPlanner` moves the arm
to them, datasets store them and the policy predicts them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Keypoint:
    position: np.ndarray      # (3,) metres, world frame
    quaternion: np.ndarray    # (4,) w, x, y, z; unit norm, w >= 0
    gripper_open: bool

    def __post_init__(self):
        p = np.asarray(self.position, dtype=float).reshape(-1)
        q = np.asarray(self.quaternion, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"Keypoint.position: expected 3 finite numbers, got {self.position!r}")
        if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1) > 1e-3:
            raise ValueError(f"Keypoint.quaternion: expected a unit quaternion (w, x, y, z), got {self.quaternion!r}")
        q = q / np.linalg.norm(q)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "quaternion", -q if q[0] < 0 else q)
        object.__setattr__(self, "gripper_open", bool(self.gripper_open))

    @classmethod
    def from_matrix(cls, X: np.ndarray, gripper_open: bool) -> "Keypoint":
        """From a 4x4 world-from-grasp-frame transform."""
        X = np.asarray(X, dtype=float)
        return cls(X[:3, 3], matrix_to_quaternion(X[:3, :3]), gripper_open)

    def rotation(self) -> np.ndarray:
        """(3, 3) rotation matrix."""
        return quaternion_to_matrix(self.quaternion)

    def matrix(self) -> np.ndarray:
        """(4, 4) world-from-grasp-frame transform."""
        X = np.eye(4)
        X[:3, :3] = self.rotation()
        X[:3, 3] = self.position
        return X

    def __eq__(self, other) -> bool:
        return (isinstance(other, Keypoint) and np.array_equal(self.position, other.position)
                and np.array_equal(self.quaternion, other.quaternion) and self.gripper_open == other.gripper_open)

    def __hash__(self):
        return hash((tuple(self.position), tuple(self.quaternion), self.gripper_open))


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (Shepperd's method), w >= 0."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q) / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
