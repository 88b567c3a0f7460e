"""A library of pose families for stress-testing pose initialisation: every frame a different pose.

Each family is an action of the synthetic generator (sequence folder `<garment>_<family>`): frame k
of the sequence is an independent random instance of the family (its own facing direction, limb
angles and shape of the pose), so a sequence of F frames holds F distinct poses. Arms: `t_pose`,
`arms_v` (raised overhead in a V), `arms_crossed`, `hands_on_hips`, `hands_behind_back`,
`reach_forward`; legs and trunk: `leg_raised` (one leg), `squat`, `lunge`, `bend_forward`, `turned`
(trunk twisted); `random`: every limb at random within the fit's joint limits, the spine and the head
at random.
Limbs are posed by bone directions (toolkit.body.limbs), so elbows and knees only bend the
anatomical way. Axes as in toolkit.synth.motion: Y up, the body faces +Z, +X is its left.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.body.limbs import half_spaces, limb_rotations, make_limb, rotation_about, twisted_hinges, unit, within_limits
from toolkit.synth.motion import ACTIONS, J, N_JOINTS, action_trajectory

FAMILIES = ("t_pose", "arms_v", "arms_crossed", "hands_on_hips", "hands_behind_back", "reach_forward",
            "leg_raised", "squat", "lunge", "bend_forward", "turned", "random")
ALL_ACTIONS = ACTIONS + FAMILIES
SMPL_PARENTS = np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21])
NAMES = sorted(J, key=J.get)
ARM = ("shoulder", "elbow", "wrist")
LEG = ("hip", "knee", "ankle")
BEND = {"arm": np.array([0.0, 0.0, 1.0]), "leg": np.array([0.0, 0.0, -1.0])}
X, Y, Z = np.eye(3)


class KeyPose:
    """Local joint rotations (24, 3, 3) of one pose, built limb by limb from bone directions."""

    def __init__(self, rest_joints: np.ndarray, rng: np.random.Generator):
        self.R = np.tile(np.eye(3), (N_JOINTS, 1, 1))
        self.rest = rest_joints
        self.rng = rng

    def deg(self, lo: float, hi: float) -> float:
        """A uniform random angle in [lo, hi] degrees, in radians."""
        return float(np.deg2rad(self.rng.uniform(lo, hi)))

    def rotate(self, joint: str, axis: np.ndarray, angle: float) -> "KeyPose":
        """Compose a rotation of `angle` rad about `axis` (parent frame) into `joint`."""
        self.R[J[joint]] = rotation_about(axis, angle)[0] @ self.R[J[joint]]
        return self

    def spine(self, pitch: float, roll: float = 0.0, yaw: float = 0.0) -> "KeyPose":
        """Bend the trunk forward by pitch, to its left by roll (rad) and turn it left by yaw, spread over
        spine1-3."""
        R = Rotation.from_rotvec([0.0, yaw, 0.0]) * Rotation.from_rotvec([pitch, 0.0, -roll])
        for j in ("spine1", "spine2", "spine3"):
            self.R[J[j]] = (R ** (1 / 3)).as_matrix() @ self.R[J[j]]
        return self

    def world(self, joint: int) -> np.ndarray:
        """World rotation (3, 3) of a joint's frame."""
        R = np.eye(3)
        while joint >= 0:
            R = self.R[joint] @ R
            joint = SMPL_PARENTS[joint]
        return R

    def limb(self, side: str, kind: str, u: np.ndarray, bend: float, twist: float = 0.0, f: np.ndarray | None = None,
             world: bool = False) -> "KeyPose":
        """Pose a left/right arm or leg: upper bone along u (3,) given for the left side (mirrored for the
        right) in the frame of the limb's parent (world: in world axes), then either the lower bone along
        f (same conventions) or the middle joint bent by `bend` rad about the rest hinge turned by twist."""
        names = [f"{side}_{n}" for n in (ARM if kind == "arm" else LEG)]
        limb = make_limb(side, NAMES, SMPL_PARENTS, self.rest, tuple(names), BEND[kind])
        mirror = np.array([1.0 if side == "left" else -1.0, 1.0, 1.0])
        to_parent = self.world(limb.parent).T if world else np.eye(3)
        u = unit(to_parent @ (np.asarray(u) * mirror))[None]
        if f is None:
            h = twisted_hinges(limb, u, np.array([twist * mirror[0]]))
            phi = np.array([bend])
        else:
            f = unit(to_parent @ (np.asarray(f) * mirror))[None]
            h = unit(np.cross(u, f))
            phi = np.arctan2(np.linalg.norm(np.cross(u, f), axis=1), np.einsum("ka,ka->k", u, f))
        Rr, Rm = limb_rotations(limb, u, h, phi)
        self.R[limb.root], self.R[limb.mid] = Rr[0], Rm[0]
        return self

    def flat_foot(self, side: str) -> "KeyPose":
        """Turn the ankle so that the foot keeps its rest orientation in world axes."""
        self.R[J[f"{side}_ankle"]] = self.world(J[f"{side}_knee"]).T
        return self

    def relaxed_arms(self) -> "KeyPose":
        """Both arms hanging (in world axes) a little away from the body, elbows slightly bent."""
        for side in ("left", "right"):
            d = unit(np.array([np.tan(self.deg(8, 25)), -1.0, np.tan(self.deg(-15, 15))]))
            self.limb(side, "arm", d, self.deg(5, 35), self.deg(-20, 20), world=True)
        return self

    def axis_angle(self) -> np.ndarray:
        """Axis-angle pose (24, 3)."""
        return Rotation.from_matrix(self.R).as_rotvec()


def _arm_dir(lateral: float, up: float, forward: float) -> np.ndarray:
    return unit(np.array([lateral, up, forward]))


def t_pose(p: KeyPose) -> None:
    for side in ("left", "right"):
        p.limb(side, "arm", _arm_dir(1.0, np.tan(p.deg(-12, 12)), np.tan(p.deg(-10, 15))), p.deg(0, 15))


def arms_v(p: KeyPose) -> None:
    for side in ("left", "right"):
        a = p.deg(35, 70)
        p.limb(side, "arm", _arm_dir(np.cos(a), np.sin(a), np.tan(p.deg(-10, 20))), p.deg(0, 25), p.deg(-30, 30))


def arms_crossed(p: KeyPose) -> None:
    for side, lift in (("left", 0.0), ("right", 0.12)):
        u = _arm_dir(p.rng.uniform(0.1, 0.3), -0.8 + lift, p.rng.uniform(0.45, 0.6))
        p.limb(side, "arm", u, 0.0, f=_arm_dir(-1.0, p.rng.uniform(0.0, 0.3) + lift, p.rng.uniform(0.25, 0.45)))


def hands_on_hips(p: KeyPose) -> None:
    for side in ("left", "right"):
        u = _arm_dir(p.rng.uniform(0.45, 0.7), -0.75, p.rng.uniform(-0.45, -0.2))
        p.limb(side, "arm", u, 0.0, f=_arm_dir(-0.55, p.rng.uniform(-0.6, -0.35), p.rng.uniform(0.35, 0.6)))


def hands_behind_back(p: KeyPose) -> None:
    for side in ("left", "right"):
        u = _arm_dir(p.rng.uniform(0.15, 0.3), -0.85, p.rng.uniform(-0.55, -0.35))
        p.limb(side, "arm", u, 0.0, f=_arm_dir(-0.9, p.rng.uniform(-0.1, 0.3), p.rng.uniform(-0.35, -0.1)))


def reach_forward(p: KeyPose) -> None:
    for side in ("left", "right"):
        u = _arm_dir(p.rng.uniform(0.0, 0.3), np.tan(p.deg(-25, 25)), 1.0)
        p.limb(side, "arm", u, p.deg(0, 30), p.deg(-30, 30))
    p.spine(p.deg(0, 20))


def leg_raised(p: KeyPose) -> None:
    side = ("left", "right")[int(p.rng.integers(2))]
    a = p.deg(45, 95)
    p.limb(side, "leg", np.array([np.tan(p.deg(-5, 20)), -np.cos(a), np.sin(a)]), p.deg(30, 110))
    p.relaxed_arms()


def squat(p: KeyPose) -> None:
    a, k, lean = p.deg(70, 100), p.deg(90, 130), p.deg(15, 40)
    p.rotate("pelvis", X, lean / 2).spine(lean / 2)
    for side in ("left", "right"):
        p.limb(side, "leg", np.array([np.tan(p.deg(5, 25)), -np.cos(a + lean / 2), np.sin(a + lean / 2)]), k)
        p.flat_foot(side)
    if p.rng.random() < 0.5:
        p.relaxed_arms()
    else:
        reach_forward(p)


def lunge(p: KeyPose) -> None:
    front, back = ("left", "right") if p.rng.random() < 0.5 else ("right", "left")
    a = p.deg(55, 90)
    p.limb(front, "leg", np.array([np.tan(p.deg(0, 12)), -np.cos(a), np.sin(a)]), p.deg(70, 100))
    p.flat_foot(front)
    b = p.deg(15, 35)
    p.limb(back, "leg", np.array([np.tan(p.deg(0, 10)), -np.cos(b), -np.sin(b)]), p.deg(20, 70))
    p.spine(p.deg(-5, 15))
    p.relaxed_arms()


def bend_forward(p: KeyPose) -> None:
    hip = p.deg(40, 75)
    p.rotate("pelvis", X, hip).spine(p.deg(10, 40), p.deg(-10, 10))
    for side in ("left", "right"):
        p.limb(side, "leg", np.array([np.tan(p.deg(3, 12)), -1.0, np.tan(p.deg(-8, 8))]), p.deg(0, 25), world=True)
    p.relaxed_arms()


def turned(p: KeyPose) -> None:
    yaw = p.deg(35, 65) * (1 if p.rng.random() < 0.5 else -1)
    p.spine(p.deg(-5, 15), p.deg(-10, 10), yaw).rotate("neck", Y, yaw / 3)
    if p.rng.random() < 0.5:
        p.relaxed_arms()
    else:
        t_pose(p)


@lru_cache(maxsize=1)
def joint_limit_spec() -> dict:
    """The joint limits of the fit (the BUFF data spec's solver.pose_search.limbs, left side)."""
    from toolkit.specs import load_spec

    return load_spec("buff")["solver"]["pose_search"]["limbs"]


def _direction_within(p: KeyPose, kind: str, max_up: float = 1.0) -> np.ndarray:
    """A direction (3,) uniform over those the joint limits allow a left upper bone of this kind (in its
    parent's frame), with a y component of at most max_up."""
    a, c = half_spaces(joint_limit_spec()[kind]["limits"], "left")
    while True:
        u = unit(p.rng.normal(size=(64, 3)))
        ok = within_limits(u, a, c) & (u[:, 1] <= max_up)
        if ok.any():
            return u[np.argmax(ok)]


def random_pose(p: KeyPose) -> None:
    """Arms and legs at random within the fit's joint limits (upper bones uniform over the directions
    the limits allow, bends uniform over their range); one leg, chosen at random, stands (pointing down
    within 45 degrees, bent at most 60) so that the body stands, crouches or kneels instead of sitting in
    the air; the spine and the head at random (they have no limits in the spec)."""
    p.spine(p.deg(-15, 50), p.deg(-25, 25), p.deg(-40, 40))
    p.rotate("neck", X, p.deg(-20, 30)).rotate("neck", Y, p.deg(-40, 40))
    lim = joint_limit_spec()
    standing = ("left", "right")[int(p.rng.integers(2))]
    for side in ("left", "right"):
        p.limb(side, "arm", _direction_within(p, "arm"), p.deg(*lim["arm"]["bend_range_deg"]), p.deg(-120, 120))
        if side == standing:
            p.limb(side, "leg", _direction_within(p, "leg", -np.cos(np.deg2rad(45))), p.deg(0, 60), p.deg(-20, 20))
        else:
            p.limb(side, "leg", _direction_within(p, "leg"), p.deg(*lim["leg"]["bend_range_deg"]), p.deg(-20, 20))


BUILDERS = {"t_pose": t_pose, "arms_v": arms_v, "arms_crossed": arms_crossed, "hands_on_hips": hands_on_hips,
            "hands_behind_back": hands_behind_back, "reach_forward": reach_forward, "leg_raised": leg_raised,
            "squat": squat, "lunge": lunge, "bend_forward": bend_forward, "turned": turned, "random": random_pose}


def family_pose(family: str, rng: np.random.Generator, rest_joints: np.ndarray, yaw: float | None = None) -> np.ndarray:
    """One random axis-angle pose (24, 3) of a family, turned by yaw rad about the vertical (None: at random)."""
    p = KeyPose(rest_joints, rng)
    BUILDERS[family](p)
    p.R[0] = rotation_about(Y, rng.uniform(-np.pi, np.pi) if yaw is None else yaw)[0] @ p.R[0]
    return p.axis_angle()


def trajectory(action: str, n_frames: int, fps: float, rng: np.random.Generator,
               rest_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose (T, 24, 3) and translation (T, 3) of a motion (toolkit.synth.motion) or a pose family (a new
    pose every frame, the body near the origin); unknown names are an error."""
    if action not in FAMILIES:
        return action_trajectory(action, n_frames, fps, rng, rest_joints)
    pose = np.stack([family_pose(action, rng, rest_joints) for _ in range(n_frames)])
    trans = np.column_stack([rng.uniform(-0.1, 0.1, n_frames), np.zeros(n_frames), rng.uniform(-0.1, 0.1, n_frames)])
    return pose, trans
