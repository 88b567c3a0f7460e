"""How the generator poses a subject's rest body: the fitting model's own linear blend skinning
(in-model subjects), or another rig the fit cannot reproduce (out-of-model subjects): skinning
weights re-diffused over the mesh, a joint set placed differently from the model's regressor,
and dual-quaternion instead of linear blending."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.body.lbs import pose_body, rodrigues, skinning_transforms, world_transforms
from toolkit.body.model import BodyModel
from toolkit.synth.mesh import smooth_vertex_field


@dataclass
class Skinning:
    """A posing rig for one subject: weights (N, J) rows summing to one, rest joints (J, 3),
    dual_quaternion (blend rigid transforms as dual quaternions instead of matrices). None weights
    and joints mean the model's own skinning about J(beta)."""

    weights: np.ndarray | None = None
    joints: np.ndarray | None = None
    dual_quaternion: bool = False

    def pose(self, model: BodyModel, pose: np.ndarray, trans: np.ndarray, beta: np.ndarray,
             template: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posed vertices (N, 3) and joints (J, 3) of a rest template (N, 3); pose (J, 3), trans (3,)."""
        if self.weights is None:
            posed = pose_body(model, pose, trans, beta=beta, template=template)
            return posed.vertices, posed.joints
        R = rodrigues(np.asarray(pose, dtype=np.float64).reshape(model.n_joints, 3))
        G = world_transforms(R, self.joints, model.parents)
        A = skinning_transforms(G, self.joints, np.asarray(trans, dtype=np.float64))
        if self.dual_quaternion:
            verts = dual_quaternion_blend(A, self.weights, template)
        else:
            T = np.einsum("nj,jab->nab", self.weights, A)
            verts = np.einsum("nab,nb->na", T[:, :, :3], template) + T[:, :, 3]
        return verts, G[:, :3, 3] + trans


def _quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (K, 4) as (w, x, y, z) of rotation matrices (K, 3, 3)."""
    return Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products (..., 4) of quaternions a, b (..., 4)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def dual_quaternion_blend(A: np.ndarray, weights: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Dual-quaternion skinning: rigid per-joint transforms A (J, 3, 4) blended with weights (N, J)
    (antipodal quaternions aligned to each point's dominant joint) and applied to points (N, 3)."""
    q = _quaternions(A[:, :, :3])
    t = np.concatenate([np.zeros((A.shape[0], 1)), A[:, :, 3]], 1)
    d = 0.5 * _qmul(t, q)
    dominant = q[weights.argmax(axis=1)]
    sign = np.sign(dominant @ q.T)
    sign[sign == 0] = 1
    ws = weights * sign
    qr, qd = ws @ q, ws @ d
    norm = np.linalg.norm(qr, axis=1, keepdims=True)
    qr, qd = qr / norm, qd / norm
    conj = qr * np.array([1, -1, -1, -1])
    p = np.concatenate([np.zeros((points.shape[0], 1)), points], 1)
    rotated = _qmul(_qmul(qr, p), conj)[:, 1:]
    translation = 2 * _qmul(qd, conj)[:, 1:]
    return rotated + translation


def other_rig(model: BodyModel, rest_joints: np.ndarray, rng: np.random.Generator, diffusion: int,
              joint_sigma_m: float) -> Skinning:
    """A rig unlike the model's: its weights diffused `diffusion` one-ring steps over the mesh,
    its joints (J, 3) moved by N(0, joint_sigma_m) per axis (mirrored left/right, midline joints kept on
    the midline, the root kept), dual-quaternion blending."""
    W = smooth_vertex_field(model.f, model.n_vertices, model.weights, diffusion)
    W = W / W.sum(axis=1, keepdims=True)
    offset = rng.normal(0, joint_sigma_m, rest_joints.shape)
    names = list(model.joint_names)
    for j, name in enumerate(names):
        if name.startswith("right_") and "left_" + name[6:] in names:
            offset[j] = offset[names.index("left_" + name[6:])] * np.array([-1.0, 1.0, 1.0])
        elif not name.startswith("left_"):
            offset[j, 0] = 0.0
    offset[0] = 0.0
    return Skinning(weights=W, joints=rest_joints + offset, dual_quaternion=True)
