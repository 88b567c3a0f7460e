"""Smooth pose trajectories (SMPL joint order, axis-angle) for the synthetic actions.

Axes: Y up, the body faces +Z, +X is the body's left. A rotation about +X by a
negative angle swings a hanging limb forward; about +Z by a negative angle
tilts the upper body to its left; about +Y by a positive angle turns it left.
Each action returns pose (T, 24, 3) and translation (T, 3) in metres; the
vertical translation is fixed later so that the feet stay on the floor.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

J = {n: i for i, n in enumerate((
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand"))}
ACTIONS = ("tilt_twist_left", "hips", "shoulders_mill", "walk", "spin", "knee")
N_JOINTS = 24
X, Y, Z = np.eye(3)


def rest_arm_angle(joints: np.ndarray) -> float:
    """Angle (rad) of the left upper arm below the horizontal in the model's rest pose (joints (24, 3))."""
    d = joints[J["left_elbow"]] - joints[J["left_shoulder"]]
    return float(np.arctan2(-d[1], d[0]))


class PoseBuilder:
    """Accumulates per-joint rotations over T frames; rotations added later act first on the
    child (R = R_added_first @ R_added_later ...)."""

    def __init__(self, n_frames: int):
        self.R = [Rotation.identity(n_frames) for _ in range(N_JOINTS)]
        self.n = n_frames

    def add(self, joint: str, axis: np.ndarray, angle: np.ndarray) -> "PoseBuilder":
        """Compose a rotation of `angle` (T,) or scalar about `axis` (3,) into `joint` (applied after
        the rotations already there, i.e. in the parent's frame)."""
        a = np.broadcast_to(np.asarray(angle, dtype=np.float64), (self.n,))
        j = J[joint]
        self.R[j] = Rotation.from_rotvec(a[:, None] * np.asarray(axis, dtype=np.float64)) * self.R[j]
        return self

    def pose(self) -> np.ndarray:
        """Axis-angle pose (T, 24, 3)."""
        return np.stack([r.as_rotvec() for r in self.R], axis=1)


def _relaxed_arms(b: PoseBuilder, rest_angle: float, down: float, elbow: float) -> None:
    """Lower both arms from the rest pose to `down` rad below horizontal, elbows bent by `elbow`."""
    b.add("left_shoulder", Z, -(down - rest_angle)).add("right_shoulder", Z, down - rest_angle)
    b.add("left_elbow", Y, -elbow).add("right_elbow", Y, elbow)


def _ease(t: np.ndarray, period: float, phase: float = 0.0) -> np.ndarray:
    """Smooth 0 -> 1 -> 0 profile (1 - cos) / 2 with the given period (s)."""
    return 0.5 - 0.5 * np.cos(2 * np.pi * t / period + phase)


def tilt_twist_left(t, rng, rest_angle):
    """Upper body tilts and twists to the left and back, arms relaxed."""
    b = PoseBuilder(t.size)
    amp = rng.uniform(0.8, 1.2)
    s = _ease(t, rng.uniform(3.2, 4.2))
    _relaxed_arms(b, rest_angle, np.deg2rad(68), 0.15)
    for j, w in (("spine1", 0.3), ("spine2", 0.35), ("spine3", 0.35)):
        b.add(j, Z, -0.38 * amp * w * s).add(j, Y, 0.55 * amp * w * s)
    b.add("neck", Z, 0.1 * s).add("left_shoulder", Z, 0.25 * s).add("right_shoulder", Z, -0.1 * s)
    trans = np.zeros((t.size, 3))
    trans[:, 0] = 0.02 * amp * s
    return b.pose(), trans


def hips(t, rng, rest_angle):
    """Hip circles: the pelvis moves and tilts on a circle, the upper body counter-rotates."""
    b = PoseBuilder(t.size)
    period = rng.uniform(1.8, 2.4)
    ph = 2 * np.pi * t / period + rng.uniform(0, 2 * np.pi)
    tilt = rng.uniform(0.1, 0.16)
    _relaxed_arms(b, rest_angle, np.deg2rad(55), 0.6)
    b.add("pelvis", X, tilt * np.sin(ph)).add("pelvis", Z, tilt * np.cos(ph))
    b.add("spine1", X, -0.6 * tilt * np.sin(ph)).add("spine1", Z, -0.6 * tilt * np.cos(ph))
    b.add("spine2", X, -0.4 * tilt * np.sin(ph)).add("spine2", Z, -0.4 * tilt * np.cos(ph))
    for side in ("left_hip", "right_hip"):
        b.add(side, X, -tilt * np.sin(ph)).add(side, Z, -tilt * np.cos(ph))
    b.add("left_knee", X, 0.12).add("right_knee", X, 0.12).add("left_hip", X, -0.06).add("right_hip", X, -0.06)
    trans = np.zeros((t.size, 3))
    r = rng.uniform(0.04, 0.06)
    trans[:, 0] = r * np.cos(ph)
    trans[:, 2] = -r * np.sin(ph)
    return b.pose(), trans


def shoulders_mill(t, rng, rest_angle):
    """Both arms swing in full circles in the sagittal plane (a windmill), out of phase."""
    b = PoseBuilder(t.size)
    period = rng.uniform(1.6, 2.2)
    ang = 2 * np.pi * t / period
    _relaxed_arms(b, rest_angle, np.deg2rad(72), 0.1)
    b.add("left_shoulder", X, -ang).add("right_shoulder", X, -ang - np.pi)
    b.add("spine2", Y, 0.08 * np.sin(ang)).add("spine3", Y, 0.06 * np.sin(ang))
    return b.pose(), np.zeros((t.size, 3))


def walk(t, rng, rest_angle):
    """Walking on a gentle arc at about 1 m/s: leg swing, knee flexion, opposite arm swing."""
    b = PoseBuilder(t.size)
    period = rng.uniform(1.0, 1.2)
    ph = 2 * np.pi * t / period
    speed = rng.uniform(0.9, 1.2)
    yaw_rate = rng.uniform(-0.15, 0.15)
    _relaxed_arms(b, rest_angle, np.deg2rad(75), 0.25)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        p = ph + (0 if sign > 0 else np.pi)
        b.add(f"{side}_hip", X, -0.42 * np.sin(p))
        b.add(f"{side}_knee", X, 0.08 + 0.55 * np.clip(np.sin(p - 1.1), 0, None) ** 1.5)
        b.add(f"{side}_ankle", X, 0.15 * np.sin(p - 0.5))
        b.add(f"{side}_shoulder", X, 0.35 * np.sin(p))
    b.add("pelvis", Y, 0.08 * np.sin(ph)).add("spine2", Y, -0.1 * np.sin(ph))
    heading = yaw_rate * (t - t.mean())
    b.add("pelvis", Y, heading)
    dist = speed * (t - t.mean())
    trans = np.zeros((t.size, 3))
    trans[:, 0] = dist * np.sin(heading)
    trans[:, 2] = dist * np.cos(heading)
    return b.pose(), trans


def spin(t, rng, rest_angle):
    """Turning on the spot (about one turn every 3 s) with arms lifted out and small steps."""
    b = PoseBuilder(t.size)
    omega = rng.choice([-1, 1]) * 2 * np.pi / rng.uniform(2.6, 3.4)
    ramp = np.clip(t / 0.4, 0, 1)
    yaw = omega * np.cumsum(ramp) * (t[1] - t[0] if t.size > 1 else 0.0)
    _relaxed_arms(b, rest_angle, np.deg2rad(rng.uniform(30, 45)), 0.3)
    step = 2 * np.pi * t / 0.7
    b.add("left_hip", X, -0.18 * np.clip(np.sin(step), 0, None)).add("left_knee", X, 0.35 * np.clip(np.sin(step), 0, None))
    b.add("right_hip", X, -0.18 * np.clip(-np.sin(step), 0, None)).add("right_knee", X, 0.35 * np.clip(-np.sin(step), 0, None))
    b.add("pelvis", Y, yaw)
    trans = np.zeros((t.size, 3))
    trans[:, 0] = 0.03 * np.sin(0.7 * t)
    return b.pose(), trans


def knee(t, rng, rest_angle):
    """Knee bends (squats): hips and knees flex, ankles keep the feet flat, torso leans forward."""
    b = PoseBuilder(t.size)
    s = _ease(t, rng.uniform(2.0, 2.6)) * rng.uniform(0.8, 1.1)
    _relaxed_arms(b, rest_angle, np.deg2rad(60), 0.2)
    hip, kn = -1.0 * s, 1.5 * s
    for side in ("left", "right"):
        b.add(f"{side}_hip", X, hip).add(f"{side}_knee", X, kn).add(f"{side}_ankle", X, -(hip + kn))
        b.add(f"{side}_shoulder", X, -0.7 * s)
    b.add("spine1", X, 0.25 * s).add("spine2", X, 0.15 * s).add("neck", X, -0.2 * s)
    return b.pose(), np.zeros((t.size, 3))


def action_trajectory(action: str, n_frames: int, fps: float, rng: np.random.Generator,
                      rest_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose (T, 24, 3) and translation (T, 3) of a named action at `fps`; unknown names are an error."""
    fns = {"tilt_twist_left": tilt_twist_left, "hips": hips, "shoulders_mill": shoulders_mill,
           "walk": walk, "spin": spin, "knee": knee}
    if action not in fns:
        raise ValueError(f"unknown synthetic action {action!r}; choose from {', '.join(ACTIONS)}")
    t = np.arange(n_frames) / fps
    return fns[action](t, rng, rest_arm_angle(rest_joints))
