"""Two-bone limbs (shoulder-elbow-wrist, hip-knee-ankle): local joint rotations from bone directions.

A limb is a root joint (shoulder, hip), a middle hinge joint (elbow, knee) and an end joint (wrist,
ankle). Its pose is given by the upper bone's direction u (unit, in the frame of the root's parent),
the hinge axis h (unit, perpendicular to u) and the bend phi (rad, 0 = straight; the end turns about
h, so phi >= 0 bends the middle joint the anatomical way only). `limb_rotations` turns (u, h, phi)
into the local rotations of the root and middle joints, for any number of limb poses at once; the
synthetic pose library and the cold-start pose search share it.

Joint limits (the data spec's `solver.pose_search.limbs`, given for the left limbs, the right ones
mirrored in x): the bend within a range, and the upper bone's direction inside half-spaces
u . a <= c. `joint_limits` gathers them per limb for the LM fit's penalty (toolkit.fit.terms.limit_term)
and the synthetic `random` poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.body.lbs import rodrigues

STRAIGHT_REST_RAD = np.deg2rad(15.0)


def unit(v: np.ndarray) -> np.ndarray:
    """Rows of v (..., 3) scaled to unit length."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def rotation_about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations (K, 3, 3) by angle (K,) rad about axis (3,) or (K, 3)."""
    angle = np.atleast_1d(np.asarray(angle, dtype=np.float64))
    axis = np.broadcast_to(unit(np.asarray(axis, dtype=np.float64)), (angle.size, 3))
    return rodrigues(axis * angle[:, None])


def minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations (K, 3, 3) taking unit a (3,) to unit b (K, 3) (b = -a: half a turn about
    an axis perpendicular to a)."""
    b = np.atleast_2d(b)
    axis = np.cross(np.broadcast_to(a, b.shape), b)
    s = np.linalg.norm(axis, axis=1)
    c = b @ a
    fallback = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    axis = np.where(s[:, None] > 1e-9, axis, fallback)
    return rotation_about(axis, np.arctan2(s, c))


@dataclass
class Limb:
    """A two-bone limb: joint indices root, mid, end; parent of root; rest upper-bone direction u0 (3,),
    rest hinge axis h0 (3,) (perpendicular to u0), rest bend phi0 (rad)."""

    name: str
    root: int
    mid: int
    end: int
    parent: int
    u0: np.ndarray
    h0: np.ndarray
    phi0: float


def make_limb(name: str, joint_names: list[str], parents: np.ndarray, rest_joints: np.ndarray,
              chain: tuple[str, str, str], bend: np.ndarray) -> Limb:
    """The limb of joints `chain` (root, mid, end names) in a rest pose (J, 3). bend (3,): the direction
    the end moves when the middle joint bends from straight (forward for an elbow, backward for a knee);
    it orients the hinge, and is the hinge's plane when the rest limb is nearly straight."""
    root, mid, end = (joint_names.index(n) for n in chain)
    u0 = unit(rest_joints[mid] - rest_joints[root])
    f0 = unit(rest_joints[end] - rest_joints[mid])
    by_bend = unit(np.cross(u0, np.asarray(bend, dtype=np.float64)))
    by_rest = np.cross(u0, f0)
    if np.arctan2(np.linalg.norm(by_rest), u0 @ f0) > STRAIGHT_REST_RAD:
        h0 = unit(by_rest) * np.sign(by_rest @ by_bend or 1.0)
    else:
        h0 = by_bend
    phi0 = float(np.arctan2(np.cross(u0, f0) @ h0, u0 @ f0))
    return Limb(name, root, mid, end, int(parents[root]), u0, h0, phi0)


def limb_rotations(limb: Limb, u: np.ndarray, h: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (K, 3, 3) of the root and of the middle joint that point the upper bone along
    u (K, 3), the hinge along h (K, 3) (both unit, h perpendicular to u, in the root's parent frame)
    and bend the middle joint by phi (K,) rad."""
    E0 = np.stack([limb.u0, limb.h0, np.cross(limb.u0, limb.h0)], axis=1)
    E = np.stack([u, h, np.cross(u, h)], axis=2)
    return E @ E0.T, rotation_about(limb.h0, np.asarray(phi) - limb.phi0)


def twisted_hinges(limb: Limb, u: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Hinge axes (K, 3) for upper-bone directions u (K, 3): the rest hinge carried along by the smallest
    rotation from u0 to u, then turned about u by twist (K,) rad."""
    h = np.einsum("kab,b->ka", minimal_rotation(limb.u0, u), limb.h0)
    return np.einsum("kab,kb->ka", rotation_about(u, twist), h)


def mirror_name(name: str) -> str:
    """The right-side joint name of a left-side one (other names unchanged)."""
    return name.replace("left_", "right_") if name.startswith("left_") else name


def half_spaces(limits: list, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Half-spaces [ax, ay, az, c] given for the left side (u . a <= c) as a (H, 3), c (H,) for a side
    (the right mirrored in x)."""
    L = np.asarray(limits, dtype=np.float64).reshape(-1, 4)
    a = L[:, :3] * (np.array([1.0, 1.0, 1.0]) if side == "left" else np.array([-1.0, 1.0, 1.0]))
    return a, L[:, 3]


def within_limits(u: np.ndarray, a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(K,) bool: directions u (K, 3) inside the half-spaces a (H, 3), c (H,)."""
    return np.all(u @ a.T <= c, axis=1)


@dataclass
class JointLimits:
    """The limits of L limbs: their Limb (rest geometry, `limbs`), kind (spec key) and side, bend range lo, hi
    (L,) rad, and the upper bones' half-spaces a (L, H, 3), c (L, H) (padded with a = 0, c = 1: never active)."""

    limbs: list
    kinds: list
    sides: list
    lo: np.ndarray
    hi: np.ndarray
    a: np.ndarray
    c: np.ndarray


def joint_limits(joint_names: list[str], parents: np.ndarray, rest_joints: np.ndarray, spec: dict) -> JointLimits:
    """The limits of every limb in spec (the data spec's `solver.pose_search.limbs`: per kind the chain
    `joints`, `bend` direction, `bend_range_deg` and `limits`, left side) on both sides, for a model with
    these joint names, parents (J,) and rest joints (J, 3); limbs whose joints the model lacks are left out."""
    limbs, kinds, sides, lo, hi, planes = [], [], [], [], [], []
    for kind, ks in spec.items():
        for side in ("left", "right"):
            chain = tuple(ks["joints"]) if side == "left" else tuple(mirror_name(n) for n in ks["joints"])
            if not all(n in joint_names for n in chain):
                continue
            limbs.append(make_limb(f"{side}_{kind}", list(joint_names), parents, rest_joints, chain,
                                   np.asarray(ks["bend"], dtype=np.float64)))
            kinds.append(kind)
            sides.append(side)
            lo_deg, hi_deg = ks["bend_range_deg"]
            lo.append(np.deg2rad(lo_deg))
            hi.append(np.deg2rad(hi_deg))
            planes.append(half_spaces(ks["limits"], side))
    H = max([len(c) for _, c in planes], default=0)
    a, c = np.zeros((len(planes), H, 3)), np.ones((len(planes), H))
    for i, (ai, ci) in enumerate(planes):
        a[i, :len(ci)], c[i, :len(ci)] = ai, ci
    return JointLimits(limbs, kinds, sides, np.array(lo), np.array(hi), a, c)
