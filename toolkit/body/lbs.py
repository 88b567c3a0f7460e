"""Linear blend skinning as a short chain of pure functions, and its inverse for points.

Conventions: metres, float64; pose is (J, 3) axis-angle per joint in the model's
kinematic order (SMPL: 24 joints), the root's rotation first; translation (3,)
is added after skinning. The joints used for skinning are J(beta) when beta is
given (so a free-form template T_Est is posed about the model's joints), else
they are regressed from the template itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.body.model import BodyModel

_SMALL = 1e-8


def angle_terms(r: np.ndarray, small_angle: float):
    """Axis-angle vectors r (K, 3) as float64, their squared angles theta^2 (K,), the mask (K,) of angles
    below small_angle, the angles with 1 where small (safe to divide by) and b = (1 - cos t) / t^2 (K,),
    Taylor-expanded where small: (r, theta2, small, safe, b)."""
    r = np.asarray(r, dtype=np.float64).reshape(-1, 3)
    theta2 = np.einsum("ki,ki->k", r, r)
    theta = np.sqrt(theta2)
    small = theta < small_angle
    safe = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - np.cos(safe)) / safe**2)
    return r, theta2, small, safe, b


def rodrigues(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (K, 3, 3) from axis-angle vectors r (K, 3); exact near zero."""
    r, theta2, small, safe, b = angle_terms(r, 1e-4)
    a = np.where(small, 1 - theta2 / 6 + theta2**2 / 120, np.sin(safe) / safe)  # sin(t)/t
    K = skew(r)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[:, None, None] * K + b[:, None, None] * (K @ K)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (K, 3, 3) of vectors v (K, 3)."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def pose_feature(R: np.ndarray) -> np.ndarray:
    """SMPL's pose-corrective feature (9 (J - 1),): (R_j - I) of every non-root joint, flattened."""
    return (R[1:] - np.eye(3)).reshape(-1)


def world_transforms(R: np.ndarray, joints: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Posed joint frames G (J, 4, 4) from local rotations R (J, 3, 3) and rest joints (J, 3)."""
    nj = R.shape[0]
    local = np.zeros((nj, 4, 4))
    local[:, :3, :3] = R
    local[:, 3, 3] = 1
    rel = joints.copy()
    rel[1:] -= joints[parents[1:]]
    local[:, :3, 3] = rel
    G = np.empty_like(local)
    G[0] = local[0]
    for j in range(1, nj):
        G[j] = G[parents[j]] @ local[j]
    return G


def skinning_transforms(G: np.ndarray, joints: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """Per-joint skinning transforms A (J, 3, 4) mapping rest points to posed points (incl. trans)."""
    A = G[:, :3, :].copy()
    A[:, :, 3] -= np.einsum("jab,jb->ja", G[:, :3, :3], joints)
    A[:, :, 3] += trans
    return A


@dataclass
class Posed:
    """A posed body: vertices (N, 3), joints (J, 3), local rotations R (J, 3, 3),
    per-joint A (J, 3, 4) and per-vertex skinning transforms (N, 3, 4), rest
    vertices fed to skinning (N, 3, after pose correctives) and rest joints (J, 3)."""

    vertices: np.ndarray
    joints: np.ndarray
    R: np.ndarray
    A: np.ndarray
    vertex_transforms: np.ndarray
    rest_vertices: np.ndarray
    rest_joints: np.ndarray


def pose_body(model: BodyModel, pose: np.ndarray | None = None, trans: np.ndarray | None = None,
              beta: np.ndarray | None = None, template: np.ndarray | None = None) -> Posed:
    """Pose T(beta) or a free-form template (N, 3) with the model's skinning.

    pose (J, 3) or (3 J,) axis-angle (None = zero pose), trans (3,), beta (B,).
    Steps: 1. rest vertices, 2. rest joints, 3. rotations, 4. pose correctives,
    5. joint frames, 6. blend the transforms per vertex and apply them.
    """
    nj = model.n_joints
    pose = np.zeros((nj, 3)) if pose is None else np.asarray(pose, dtype=np.float64).reshape(nj, 3)
    trans = np.zeros(3) if trans is None else np.asarray(trans, dtype=np.float64).reshape(3)
    rest = model.rest_shape(beta) if template is None else np.asarray(template, dtype=np.float64)
    joints = model.rest_joints(beta) if (beta is not None or template is None) else model.J_regress(rest)
    R = rodrigues(pose)
    if model.posedirs is not None:
        rest = rest + model.posedirs @ pose_feature(R)
    G = world_transforms(R, joints, model.parents)
    A = skinning_transforms(G, joints, trans)
    T = (model.weights @ A.reshape(nj, 12)).reshape(-1, 3, 4)
    verts = np.einsum("nab,nb->na", T[:, :, :3], rest) + T[:, :, 3]
    return Posed(vertices=verts, joints=G[:, :3, 3] + trans, R=R, A=A, vertex_transforms=T,
                 rest_vertices=rest, rest_joints=joints)


def apply_transforms(points: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Apply per-point affine transforms (P, 3, 4) to points (P, 3)."""
    return np.einsum("pab,pb->pa", transforms[:, :, :3], points) + transforms[:, :, 3]


def unpose_points(points: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Invert per-point skinning transforms (P, 3, 4): rest-pose positions (P, 3) of posed points (P, 3)."""
    rhs = points - transforms[:, :, 3]
    return np.linalg.solve(transforms[:, :, :3], rhs[:, :, None])[:, :, 0]
