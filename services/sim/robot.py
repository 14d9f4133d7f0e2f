"""Franka Panda: 7-D end-effector delta actions through accurate IK, gripper, per-step limits."""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data

from services.sim.world import World, rgba

EE_LINK = 11  # panda_grasptarget: the point between the fingertips
HAND_LINKS = (8, 9, 10)  # hand, left finger, right finger: the visual fiducial
ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
FINGER_OPEN_M = 0.04
REST_JOINTS = (0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785)
ARM_RGB = (200, 200, 205)
DOWN_XYZW = (1.0, 0.0, 0.0, 0.0)  # tool z pointing at the table, fingers along world y
HOME_M = (0.45, 0.0, 0.25)  # start pose of every episode: above the table, in view


@dataclass(frozen=True)
class Limits:
    """Per-step action limits and the workspace the end effector is kept in (metres, radians)."""

    max_step_m: float = 0.05
    max_rot_rad: float = 0.25
    max_tilt_rad: float = 0.8  # tool axis vs straight down: beyond this IK loses the table
    workspace_min_m: tuple[float, float, float] = (0.25, -0.45, 0.005)
    workspace_max_m: tuple[float, float, float] = (0.85, 0.45, 0.4)
    max_reach_m: float = 0.78  # horizontal distance from the base axis the tool-down arm reaches


@dataclass
class ArmState:
    """The commanded pose the arm servos to (kept across steps so small deltas do not drift)."""

    target_pos: np.ndarray
    target_rot: np.ndarray  # 3×3
    grip_closed: bool = False
    clipped: dict[str, bool] = field(default_factory=dict)


def low_poly_panda_urdf() -> str:
    """The stock Panda URDF drawn with its collision meshes (~50× fewer triangles).

    TinyRenderer's cost is dominated by the arm's visual meshes (MBs of OBJ); the collision hulls
    keep the silhouette, and the colours are ours anyway. Written atomically through a uniquely
    named temporary file, so envs built at once (threads or processes) never trip over each other.
    """
    root = Path(pybullet_data.getDataPath()) / "franka_panda"
    text = (root / "panda.urdf").read_text()
    text = text.replace("meshes/visual/", "meshes/collision/")
    text = text.replace("package://", f"{root.as_posix()}/")
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"vlmpc-sim-panda-{digest}.urdf"
    if not path.exists():  # the name carries the content digest; replace is atomic
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return str(path)


def axis_angle_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: axis-angle vector → rotation matrix."""
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return np.eye(3)
    k = rotvec / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R: np.ndarray = np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * (Kx @ Kx)
    return R


def matrix_to_quat(R: np.ndarray) -> list[float]:
    """3×3 rotation → xyzw quaternion (Shepperd's method, numerically safe)."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    return [float(v) for v in q]


class Panda:
    """The arm on the world's table; ``apply`` turns one clipped action into joint targets."""

    def __init__(
        self,
        world: World,
        gripper_rgb: tuple[int, int, int],
        limits: Limits,
        low_poly: bool = True,
    ) -> None:
        self.world = world
        self.c = world.client
        self.limits = limits
        urdf = low_poly_panda_urdf() if low_poly else "franka_panda/panda.urdf"
        self.uid = world.load_urdf("panda", urdf, useFixedBase=True, basePosition=[0, 0, 0])
        info = [self.c.getJointInfo(self.uid, j) for j in ARM_JOINTS]
        # null-space IK needs limits for every movable joint: the 7 arm joints + 2 fingers
        self._lower = [i[8] for i in info] + [0.0, 0.0]
        self._upper = [i[9] for i in info] + [FINGER_OPEN_M, FINGER_OPEN_M]
        self._ranges = [u - lo for lo, u in zip(self._lower, self._upper, strict=True)]
        for link in range(-1, self.c.getNumJoints(self.uid)):
            colour = gripper_rgb if link in HAND_LINKS else ARM_RGB
            self.c.changeVisualShape(self.uid, link, rgbaColor=rgba(colour))
        for j in FINGER_JOINTS:
            self.c.changeDynamics(self.uid, j, lateralFriction=2.0, spinningFriction=0.01)
        for j, q in enumerate(REST_JOINTS):
            self.c.resetJointState(self.uid, j, q)
        for j in FINGER_JOINTS:
            self.c.resetJointState(self.uid, j, FINGER_OPEN_M)
        self.teleport(np.asarray(HOME_M), np.diag([1.0, -1.0, -1.0]), grip_closed=False)

    # -- kinematics -----------------------------------------------------------------------------
    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        ls = self.c.getLinkState(self.uid, EE_LINK, computeForwardKinematics=True)
        R = np.asarray(self.c.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
        return np.asarray(ls[4], dtype=np.float64), R

    def ee_position(self) -> np.ndarray:
        ls = self.c.getLinkState(self.uid, EE_LINK, computeForwardKinematics=True)
        return np.asarray(ls[4], dtype=np.float64)

    def ee_quat(self) -> np.ndarray:
        ls = self.c.getLinkState(self.uid, EE_LINK, computeForwardKinematics=True)
        return np.asarray(ls[5], dtype=np.float64)

    def gripper_width_m(self) -> float:
        return float(sum(self.c.getJointState(self.uid, j)[0] for j in FINGER_JOINTS))

    def ik(self, pos: np.ndarray, rot: np.ndarray) -> list[float]:
        # null space pulls toward the rest pose, except the last wrist joint: yaw is its job
        fingers = [self.c.getJointState(self.uid, j)[0] for j in FINGER_JOINTS]
        rest = [*REST_JOINTS[:6], self.c.getJointState(self.uid, 6)[0], *fingers]
        q = self.c.calculateInverseKinematics(
            self.uid,
            EE_LINK,
            list(pos),
            matrix_to_quat(rot),
            lowerLimits=self._lower,
            upperLimits=self._upper,
            jointRanges=self._ranges,
            restPoses=rest,
            maxNumIterations=100,
            residualThreshold=1e-5,
        )
        return list(q[:7])

    def teleport(self, pos: np.ndarray, rot: np.ndarray, grip_closed: bool) -> None:
        """Put the arm at a pose directly (goal images); a few IK passes from the new seed."""
        for _ in range(4):
            for j, q in enumerate(self.ik(pos, rot)):
                self.c.resetJointState(self.uid, j, q)
        width = 0.0 if grip_closed else FINGER_OPEN_M
        for j in FINGER_JOINTS:
            self.c.resetJointState(self.uid, j, width)
        self.state = ArmState(target_pos=np.array(pos, float), target_rot=rot.copy())
        self.state.grip_closed = grip_closed
        self.drive()

    # -- control --------------------------------------------------------------------------------
    def apply(self, action: np.ndarray) -> dict[str, bool]:
        """Clip one action, update the commanded pose and set the joint motor targets."""
        lim, st = self.limits, self.state
        d = np.asarray(action[:3], np.float64)
        clipped = {"translation": False, "rotation": False, "workspace": False, "tilt": False}
        norm = float(np.linalg.norm(d))
        if norm > lim.max_step_m:
            d *= lim.max_step_m / norm
            clipped["translation"] = True
        measured = self.ee_position()
        # re-anchor on the measured pose when blocked, so a pushed-against target cannot wind up
        base = st.target_pos if np.linalg.norm(st.target_pos - measured) < 0.01 else measured
        goal = base + d
        lo, hi = np.asarray(lim.workspace_min_m), np.asarray(lim.workspace_max_m)
        bounded = np.clip(goal, lo, hi)
        reach = float(np.hypot(bounded[0], bounded[1]))
        if reach > lim.max_reach_m:
            bounded[:2] *= lim.max_reach_m / reach
        clipped["workspace"] = bool(np.any(np.abs(bounded - goal) > 1e-9))
        r = np.asarray(action[3:6], np.float64)
        rnorm = float(np.linalg.norm(r))
        if rnorm > lim.max_rot_rad:
            r *= lim.max_rot_rad / rnorm
            clipped["rotation"] = True
        rot = axis_angle_matrix(r) @ st.target_rot
        if np.arccos(np.clip(-rot[2, 2], -1.0, 1.0)) > lim.max_tilt_rad:
            rot = st.target_rot  # refuse the rotation part that would tip the tool too far
            clipped["tilt"] = True
        st.target_pos, st.target_rot = bounded, rot
        st.grip_closed = bool(action[6] >= 0.5)
        st.clipped = clipped
        self.drive()
        return clipped

    def drive(self) -> None:
        st = self.state
        q = self.ik(st.target_pos, st.target_rot)
        self.c.setJointMotorControlArray(
            self.uid,
            list(ARM_JOINTS),
            pb.POSITION_CONTROL,
            targetPositions=q,
            forces=[87.0] * 4 + [12.0] * 3,
            positionGains=[0.2] * 7,
        )
        width = 0.0 if st.grip_closed else FINGER_OPEN_M
        self.c.setJointMotorControlArray(
            self.uid,
            list(FINGER_JOINTS),
            pb.POSITION_CONTROL,
            targetPositions=[width, width],
            forces=[40.0, 40.0],
            positionGains=[0.05, 0.05],
        )
