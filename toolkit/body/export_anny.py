"""Export the shipped SMPL-format body models from the Apache-2.0 Anny package.

Run once, in a virtual environment with the optional extra (install torch first so
pip takes the CPU wheel)::

    pip install torch==2.13.0 && pip install '.[anny]'
    ANNY_CACHE_DIR=/tmp/anny WARP_CACHE_PATH=/tmp/anny python -m toolkit.body.export_anny \
        --out toolkit/body/models --report

What it does, per model (female, male, neutral on a ~7k-vertex mesh; test on ~1.2k):
1. samples realistic adult phenotypes with `anny.shape_distribution.SimpleShapeDistribution`
   (morphological age 18-70; gender in [0.7, 1] for female, [0, 0.3] for male, both for
   neutral) and reads their rest meshes and bone heads (`get_rest_model`'s rest vertices);
2. converts Anny's axes (Z up, facing -Y) to SMPL's (Y up, facing +Z): p = (x, z, -y), and
   moves the mean body so it stands on y = 0 with the pelvis above the origin;
3. decimates Anny's `notoes` topology (12,272 vertices) with Open3D's quadric decimation,
   projects the new vertices onto the original surface and transfers everything through
   those barycentric coordinates; checks the mesh is watertight, manifold, one piece,
   free of self-intersections and oriented outwards;
4. groups Anny's 104 bones into SMPL's 24 joints (skinning weights summed, joint positions
   from bone heads, see `JOINT_GROUPS`);
5. shape space: PCA of the sampled rest meshes, 10 components scaled so beta ~ N(0, I);
6. joint regressor: per joint, non-negative sum-to-one weights over the vertices nearest to
   the joint, fitted to Anny's joint positions over all sampled shapes;
7. no pose correctives (Anny has none).
`--report` measures, on bodies held out of the PCA, the shape reconstruction error, the
joint regressor error per joint and the gap between `toolkit.body.lbs.pose_body` and
Anny's own skinning for a few poses. The runtime never imports this module.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import nnls
from scipy.spatial import cKDTree

from toolkit.body.model import SMPL_JOINT_NAMES, SMPL_PARENTS, BodyModel

ANNY_TO_SMPL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
LICENCE = ("Apache-2.0; derived from Anny (c) 2025 NAVER Corp., Apache-2.0; "
           "based on MakeHuman/MPFB2 assets, CC0 1.0 (see NOTICE)")
GENDER_RANGES = {"female": ((0.7, 1.0),), "male": ((0.0, 0.3),), "neutral": ((0.0, 0.3), (0.7, 1.0))}
ADULT_AGES = (18.0, 70.0)
N_BETAS = 10
TEST_POSES = ("arms_down", "walk", "sit", "random")


def _side(names: tuple[str, ...], s: str) -> tuple[str, ...]:
    return tuple(f"{n}.{s}" for n in names)


def _joint_groups() -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
    """SMPL joint -> (Anny bones whose skinning weights it sums, bones whose heads it averages)."""
    toes = tuple(f"toe{i}-{k}" for i in range(1, 6) for k in range(1, 4) if not (i == 1 and k == 3))
    thumb = ("finger1-1", "finger1-2", "finger1-3")
    fingers = tuple(f"finger{i}-{k}" for i in range(2, 6) for k in range(1, 4))
    groups = {
        "pelvis": (("root", "pelvis.L", "pelvis.R", "spine05", "spine04"), ("root",)),
        "spine1": (("spine03",), ("spine03",)),
        "spine2": (("spine02",), ("spine02",)),
        "spine3": (("spine01",), ("spine01",)),
        "neck": (("neck01", "neck02", "neck03"), ("neck01",)),
        "head": (("head", "eye.L", "eye.R"), ("head",)),
    }
    for s, side in (("L", "left"), ("R", "right")):
        groups.update({
            f"{side}_hip": (_side(("upperleg01", "upperleg02"), s), _side(("upperleg01",), s)),
            f"{side}_knee": (_side(("lowerleg01", "lowerleg02"), s), _side(("lowerleg01",), s)),
            f"{side}_ankle": (_side(("foot",), s), _side(("foot",), s)),
            f"{side}_foot": (_side(toes, s), _side(tuple(f"toe{i}-1" for i in range(1, 6)), s)),
            f"{side}_collar": (_side(("clavicle", "shoulder01"), s), _side(("clavicle",), s)),
            f"{side}_shoulder": (_side(("upperarm01", "upperarm02"), s), _side(("upperarm01",), s)),
            f"{side}_elbow": (_side(("lowerarm01", "lowerarm02"), s), _side(("lowerarm01",), s)),
            f"{side}_wrist": (_side(("wrist", "metacarpal1", "metacarpal2", "metacarpal3", "metacarpal4")
                                    + thumb, s), _side(("wrist",), s)),
            f"{side}_hand": (_side(fingers, s), _side(tuple(f"finger{i}-1" for i in range(2, 6)), s)),
        })
    return {name: groups[name] for name in SMPL_JOINT_NAMES}


JOINT_GROUPS = _joint_groups()


@dataclass
class RestStates:
    """Sampled Anny bodies in SMPL axes: phenotypes {label: (S,)}, vertices (S, N, 3) on Anny's
    mesh, bone heads (S, 104, 3) and SMPL joint positions (S, 24, 3)."""

    phenotypes: dict
    vertices: np.ndarray
    bone_heads: np.ndarray
    joints: np.ndarray


@dataclass
class Topology:
    """The exported mesh: vertices (M, 3), faces (F, 3) and the barycentric map (M, N) from
    Anny's mesh vertices to them."""

    vertices: np.ndarray
    faces: np.ndarray
    transfer: sp.csr_matrix


def _torch():
    import torch

    return torch


def anny_model(topology: str = "notoes"):
    """Anny's float64 LBS model on one of its own topologies (never smpl/smplx)."""
    import anny

    if topology in ("smpl", "smplx"):
        raise ValueError("the smpl/smplx topologies download non-commercial data; use notoes")
    return anny.Anny(topology=topology, skinning_method="lbs").to(_torch().float64)


def sample_phenotypes(model, n: int, gender: str, seed: int) -> dict:
    """n realistic adult phenotypes {label: (n,) tensor} of the given gender ('neutral' = both)."""
    torch = _torch()
    from anny.shape_distribution import SimpleShapeDistribution

    torch.manual_seed(seed)
    ranges = GENDER_RANGES[gender]
    out = []
    for k, (lo, hi) in enumerate(ranges):
        count = n // len(ranges) + (k < n % len(ranges))
        dist = SimpleShapeDistribution(
            model,
            morphological_age_distribution=torch.distributions.Uniform(
                torch.tensor(ADULT_AGES[0], dtype=torch.float64), torch.tensor(ADULT_AGES[1], dtype=torch.float64)),
            gender_distribution=torch.distributions.Uniform(
                torch.tensor(lo, dtype=torch.float64), torch.tensor(hi, dtype=torch.float64)))
        out.append(dist.sample(count)[1])
    return {key: torch.cat([o[key] for o in out]) for key in out[0]}


def _to_smpl(p: np.ndarray) -> np.ndarray:
    return p @ ANNY_TO_SMPL.T


def _blend_coefficients(model, phenotypes: dict):
    """Anny's blendshape coefficients (S, K) of phenotypes {label: (S,) tensor}."""
    _, ph, local, facial = model.get_tensor_inputs(None, phenotypes, None, None)
    return model._get_phenotype_blendshape_coefficients(ph, local, facial)


def joint_positions(bone_heads: np.ndarray, bone_labels: list[str]) -> np.ndarray:
    """SMPL joint positions (S, 24, 3) as means of the grouped Anny bone heads (S, B, 3)."""
    index = {b: i for i, b in enumerate(bone_labels)}
    return np.stack([bone_heads[:, [index[b] for b in heads]].mean(1) for _, heads in JOINT_GROUPS.values()], 1)


def rest_states(model, phenotypes: dict, batch: int = 100) -> RestStates:
    """Rest vertices, bone heads and joints of the phenotypes, in SMPL axes (float64)."""
    torch = _torch()
    from tqdm import tqdm

    n = len(next(iter(phenotypes.values())))
    verts, heads = [], []
    with torch.no_grad():
        for s in tqdm(range(0, n, batch), desc="anny rest shapes", leave=False):
            coeffs = _blend_coefficients(model, {k: v[s:s + batch] for k, v in phenotypes.items()})
            rest = model.get_rest_model(coeffs)
            verts.append(_to_smpl(rest["rest_vertices"].numpy()))
            heads.append(_to_smpl(rest["rest_bone_heads"].numpy()))
    heads = np.concatenate(heads)
    return RestStates({k: v.numpy() for k, v in phenotypes.items()}, np.concatenate(verts), heads,
                      joint_positions(heads, list(model.bone_labels)))


def grouped_weights(model, transfer: sp.csr_matrix) -> np.ndarray:
    """Skinning weights (M, 24) of the exported vertices: Anny's bone weights summed per SMPL joint."""
    vw = model.vertex_bone_weights.numpy()
    vi = model.vertex_bone_indices.numpy()
    labels = list(model.bone_labels)
    bone_to_joint = np.full(len(labels), -1)
    for j, (bones, _) in enumerate(JOINT_GROUPS.values()):
        bone_to_joint[[labels.index(b) for b in bones]] = j
    if np.any(bone_to_joint < 0):
        raise ValueError(f"bones not grouped: {[labels[i] for i in np.flatnonzero(bone_to_joint < 0)]}")
    rows = np.repeat(np.arange(vw.shape[0]), vw.shape[1])
    W = sp.csr_matrix((vw.ravel(), (rows, bone_to_joint[vi.ravel()])), shape=(vw.shape[0], 24)).toarray()
    W = np.asarray(transfer @ W)
    return W / W.sum(1, keepdims=True)


def _o3d_mesh(V: np.ndarray, F: np.ndarray):
    import open3d as o3d

    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))


def check_mesh(V: np.ndarray, F: np.ndarray, name: str) -> dict:
    """Raise unless the mesh (V (N, 3), F (F, 3)) is watertight, manifold, one piece, free of
    self-intersections, uses every vertex and encloses a positive volume; returns the checks."""
    mesh = _o3d_mesh(V, F)
    _, counts, _ = mesh.cluster_connected_triangles()
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    checks = dict(
        watertight=mesh.is_watertight(), edge_manifold=mesh.is_edge_manifold(),
        vertex_manifold=mesh.is_vertex_manifold(), self_intersecting=mesh.is_self_intersecting(),
        components=len(counts), unreferenced=int(V.shape[0] - np.unique(F).size),
        volume=float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6),
    )
    good = (checks["watertight"] and checks["edge_manifold"] and checks["vertex_manifold"]
            and not checks["self_intersecting"] and checks["components"] == 1
            and checks["unreferenced"] == 0 and checks["volume"] > 0)
    if not good:
        raise RuntimeError(f"{name}: mesh fails the checks {checks}")
    return checks


def surface_map(V: np.ndarray, F: np.ndarray, points: np.ndarray) -> sp.csr_matrix:
    """Barycentric map (P, N) from the mesh vertices V (N, 3), F to its closest points to `points` (P, 3)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    ans = scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
    tri = ans["primitive_ids"].numpy().astype(np.int64)
    uv = ans["primitive_uvs"].numpy().astype(np.float64)
    bary = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1).clip(0, 1)
    bary /= bary.sum(1, keepdims=True)
    rows = np.repeat(np.arange(points.shape[0]), 3)
    return sp.csr_matrix((bary.ravel(), (rows, F[tri].ravel())), shape=(points.shape[0], V.shape[0]))


def untangle(transfer: sp.csr_matrix, shapes: list[np.ndarray], F: np.ndarray, rounds: int = 30) -> sp.csr_matrix:
    """Smooth the transfer rows (M, N) of the vertices of self-intersecting triangles of the meshes
    (transfer @ V, F), V in `shapes` (each (N, 3)), towards their neighbours' until none has any
    (or `rounds` are done)."""
    M = transfer.shape[0]
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    adj = sp.csr_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(M, M))
    adj = ((adj + adj.T) > 0).astype(np.float64)
    ring_mean = sp.diags(1.0 / np.asarray(adj.sum(1)).ravel()) @ adj
    for _ in range(rounds):
        pairs = [np.asarray(_o3d_mesh(np.asarray(transfer @ V), F).get_self_intersecting_triangles()).reshape(-1)
                 for V in shapes]
        bad = np.unique(F[np.concatenate(pairs).astype(np.int64)])
        if bad.size == 0:
            break
        mask = np.zeros(M)
        mask[bad] = 0.5
        transfer = (sp.diags(1 - mask) @ transfer + sp.diags(mask) @ (ring_mean @ transfer)).tocsr()
    return transfer


def decimate(shapes: list[np.ndarray], F: np.ndarray, n_vertices: int, tries: int = 20) -> tuple[Topology, dict]:
    """A decimation of the mesh (shapes[0] (N, 3), F) to about n_vertices vertices whose vertices
    lie on the original surface and which passes `check_mesh` for every shape in `shapes` (the
    first of a few nearby targets that does), with the checks of shapes[0]; the identity when
    n_vertices >= N."""
    V = shapes[0]
    if n_vertices >= V.shape[0]:
        return Topology(V.copy(), F.copy(), sp.identity(V.shape[0], format="csr")), check_mesh(V, F, "mesh")
    failures = []
    for k in range(tries):
        target = n_vertices + (k + 1) // 2 * (1 if k % 2 else -1) * 4
        mesh = _o3d_mesh(V, F).simplify_quadric_decimation(target_number_of_triangles=2 * target - 4)
        mesh.remove_unreferenced_vertices()
        Fd = np.asarray(mesh.triangles).astype(np.int64)
        transfer = untangle(surface_map(V, F, np.asarray(mesh.vertices)), shapes, Fd)
        topology = Topology(np.asarray(transfer @ V), Fd, transfer)
        try:
            checks = [check_mesh(np.asarray(transfer @ S), Fd, f"decimation to {target} vertices, shape {i}")
                      for i, S in enumerate(shapes)]
            return topology, checks[0]
        except RuntimeError as exc:
            failures.append(str(exc))
    raise RuntimeError("no clean decimation found:\n" + "\n".join(failures))


def shape_space(verts: np.ndarray, n: int = N_BETAS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of rest meshes (S, M, 3): mean (M, 3), shapedirs (M, 3, n) scaled to unit-variance
    coefficients, and the explained variance ratios (n,)."""
    S, M, _ = verts.shape
    mean = verts.mean(0)
    X = (verts - mean).reshape(S, -1)
    evals, evecs = np.linalg.eigh(X @ X.T)
    order = np.argsort(evals)[::-1][:n]
    comps = (evecs[:, order].T @ X) / np.sqrt(evals[order])[:, None]
    sigma = np.sqrt(evals[order] / (S - 1))
    shapedirs = (comps * sigma[:, None]).reshape(n, M, 3).transpose(1, 2, 0)
    return mean, shapedirs, evals[order] / evals.sum()


def project_betas(shapedirs: np.ndarray, mean: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Least-squares shape coefficients (S, B) of rest meshes (S, M, 3)."""
    D = shapedirs.reshape(-1, shapedirs.shape[2])
    return np.linalg.lstsq(D, (verts - mean).reshape(verts.shape[0], -1).T, rcond=None)[0].T


def regressor_candidates(mean: np.ndarray, joints: np.ndarray, parts: np.ndarray, parents: np.ndarray,
                         half_width: float = 0.03, radius_factor: float = 3.0,
                         max_ball: int = 800) -> list[np.ndarray]:
    """Per joint, the vertex indices a regressor may use: the ring where the plane through the
    joint across its bone (to its children, or from its parent for leaves) cuts the mean mesh
    (mean (M, 3)) within half_width, restricted to the parts (M,) of the joint, its parent and
    children, plus the vertices within radius_factor times the joint's distance to the surface."""
    tree = cKDTree(mean)
    dmin, _ = tree.query(joints)
    out = []
    for j in range(joints.shape[0]):
        kids = np.flatnonzero(parents == j)
        axis = joints[kids].mean(0) - joints[j] if kids.size else joints[j] - joints[parents[j]]
        axis /= np.linalg.norm(axis)
        near = np.concatenate([[j], kids, [parents[j]] if parents[j] >= 0 else []]).astype(np.int64)
        ring = np.flatnonzero(np.isin(parts, near) & (np.abs((mean - joints[j]) @ axis) < half_width))
        dist, ball = tree.query(joints[j], k=min(max_ball, mean.shape[0]),
                                distance_upper_bound=max(radius_factor * dmin[j], 0.02))
        out.append(np.union1d(ring, ball[np.isfinite(dist)]))
    return out


def fit_regressor(verts: np.ndarray, joints: np.ndarray, candidates: list[np.ndarray],
                  smooth: float = 1e-6) -> sp.csr_matrix:
    """Joint regressor (J, M) fitted to joints (S, J, 3) of rest meshes verts (S, M, 3): per joint,
    non-negative weights summing to one over its candidate vertices; `smooth` is a small ridge
    that spreads the weights."""
    S, M, _ = verts.shape
    scale = np.sqrt(3 * S)
    rows, cols, vals = [], [], []
    for j, cand in enumerate(candidates):
        k = cand.size
        A = verts[:, cand, :].transpose(0, 2, 1).reshape(3 * S, k)
        A_aug = np.vstack([A, 1e3 * scale * np.ones((1, k)), np.sqrt(smooth) * scale * np.eye(k)])
        b_aug = np.concatenate([joints[:, j, :].reshape(3 * S), [1e3 * scale], np.zeros(k)])
        w, _ = nnls(A_aug, b_aug, maxiter=100 * k)
        keep = w > 1e-6 * w.max()
        rows.append(np.full(keep.sum(), j))
        cols.append(cand[keep])
        vals.append(w[keep] / w[keep].sum())
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(len(candidates), M))


def build_body_model(train: RestStates, topology: Topology, weights: np.ndarray, gender: str,
                     offset: np.ndarray, source: str) -> tuple[BodyModel, np.ndarray]:
    """The SMPL-format model fitted to the training bodies; also returns the explained variance ratios."""
    verts = _transfer_all(topology.transfer, train.vertices) + offset
    mean, shapedirs, explained = shape_space(verts)
    joints = train.joints + offset
    parents = np.array(SMPL_PARENTS)
    candidates = regressor_candidates(mean, joints.mean(0), weights.argmax(1), parents)
    regressor = fit_regressor(verts, joints, candidates)
    model = BodyModel(v_template=mean, f=topology.faces, shapedirs=shapedirs, J_regressor=regressor,
                      weights=weights, parents=np.array(SMPL_PARENTS), posedirs=None, gender=gender,
                      joint_names=SMPL_JOINT_NAMES, source=source, licence=LICENCE)
    return model, explained


def _transfer_all(transfer: sp.csr_matrix, verts: np.ndarray) -> np.ndarray:
    """Map rest meshes (S, N, 3) on Anny's mesh to the exported mesh: (S, M, 3)."""
    S, N, _ = verts.shape
    out = transfer @ verts.transpose(1, 0, 2).reshape(N, S * 3)
    return np.asarray(out).reshape(-1, S, 3).transpose(1, 0, 2)


def _pose(name: str, rng: np.random.Generator) -> np.ndarray:
    """A named test pose (24, 3) axis-angle in SMPL axes."""
    idx = {n: i for i, n in enumerate(SMPL_JOINT_NAMES)}
    pose = np.zeros((24, 3))
    if name == "arms_down":
        pose[idx["left_shoulder"]] = (0, 0, -0.9)
        pose[idx["right_shoulder"]] = (0, 0, 0.9)
        pose[idx["left_elbow"]] = (0, -0.4, 0)
    elif name == "walk":
        pose[idx["left_hip"]] = (-0.5, 0, 0)
        pose[idx["right_hip"]] = (0.35, 0, 0)
        pose[idx["left_knee"]] = (0.3, 0, 0)
        pose[idx["right_knee"]] = (0.7, 0, 0)
        pose[idx["left_shoulder"]] = (0.3, 0, -0.8)
        pose[idx["right_shoulder"]] = (-0.3, 0, 0.8)
        pose[idx["spine2"]] = (0, 0.2, 0)
    elif name == "sit":
        pose[idx["pelvis"]] = (0.1, 0.3, 0)
        pose[idx["left_hip"]] = (-1.4, 0, 0.1)
        pose[idx["right_hip"]] = (-1.4, 0, -0.1)
        pose[idx["left_knee"]] = (1.4, 0, 0)
        pose[idx["right_knee"]] = (1.4, 0, 0)
        pose[idx["head"]] = (0.3, 0, 0)
    else:
        pose = rng.normal(0, 0.25, (24, 3))
    return pose


def anny_posed(model, phenotypes: dict, pose: np.ndarray) -> np.ndarray:
    """Anny's own LBS of the phenotypes (1 body) posed with an SMPL pose (24, 3): every bone of a
    joint's group takes that joint's world rotation (world-orient), the root stays in place.
    Returns vertices (N, 3) in SMPL axes."""
    torch = _torch()
    from toolkit.body.lbs import rodrigues

    R = rodrigues(pose)
    G = np.empty_like(R)
    for j, p in enumerate(SMPL_PARENTS):
        G[j] = R[j] if p < 0 else G[p] @ R[j]
    G_anny = ANNY_TO_SMPL.T @ G @ ANNY_TO_SMPL
    labels = list(model.bone_labels)
    bone_joint = np.zeros(len(labels), dtype=np.int64)
    for j, (bones, _) in enumerate(JOINT_GROUPS.values()):
        bone_joint[[labels.index(b) for b in bones]] = j
    with torch.no_grad():
        coeffs = _blend_coefficients(model, phenotypes)
        rest = model.get_rest_model(coeffs)
        R_rest = rest["rest_bone_poses"][0, :, :3, :3].numpy()
        delta = np.tile(np.eye(4), (len(labels), 1, 1))
        delta[:, :3, :3] = G_anny[bone_joint] @ R_rest
        delta[0, :3, 3] = rest["rest_bone_heads"][0, 0].numpy()
        out = model(pose_parameters=torch.from_numpy(delta)[None], phenotype_kwargs=phenotypes,
                    pose_parameterization="world-orient")
    return _to_smpl(out["vertices"][0].numpy())


def report(name: str, model: BodyModel, explained: np.ndarray, test: RestStates, topology: Topology,
           offset: np.ndarray, anny, n_lbs: int = 3) -> dict:
    """Held-out figures (mm): shape reconstruction, joint regressor per joint, LBS vs Anny."""
    from toolkit.body.lbs import pose_body

    verts = _transfer_all(topology.transfer, test.vertices) + offset
    betas = project_betas(model.shapedirs, model.v_template, verts)
    recon = model.v_template + np.einsum("mcb,sb->smc", model.shapedirs, betas)
    rec_err = np.linalg.norm(recon - verts, axis=2) * 1000
    J = np.stack([model.J_regress(v) for v in verts])
    j_err = np.linalg.norm(J - (test.joints + offset), axis=2) * 1000
    rng = np.random.default_rng(0)
    lbs = {}
    for pose_name in TEST_POSES:
        pose = _pose(pose_name, rng)
        gaps = []
        for s in range(n_lbs):
            ph = {k: _torch().as_tensor(v[s:s + 1]) for k, v in test.phenotypes.items()}
            theirs = topology.transfer @ anny_posed(anny, ph, pose) + offset
            ours = pose_body(model, pose, template=verts[s]).vertices
            gaps.append(np.linalg.norm(ours - theirs, axis=1) * 1000)
        gaps = np.concatenate(gaps)
        lbs[pose_name] = (float(gaps.mean()), float(np.percentile(gaps, 99)), float(gaps.max()))
    res = dict(explained=float(explained.sum()), recon_mean=float(rec_err.mean()), recon_max=float(rec_err.max()),
               joint_mean=j_err.mean(0), joint_max=j_err.max(0), lbs=lbs, n_test=len(verts),
               beta_std=betas.std(0))
    print(f"\n== {name}: {model.n_vertices} vertices, {model.f.shape[0]} faces, {model.n_betas} betas "
          f"({100 * res['explained']:.3f}% of the training variance); held-out bodies: {res['n_test']}")
    print(f"shape reconstruction error (mm): mean {res['recon_mean']:.2f}, max {res['recon_max']:.2f}")
    print("held-out beta std per component: " + " ".join(f"{x:.2f}" for x in res["beta_std"]))
    print("joint regressor error (mm), mean / max per joint:")
    for j, jn in enumerate(model.joint_names):
        print(f"  {jn:15s} {res['joint_mean'][j]:6.2f} / {res['joint_max'][j]:6.2f}")
    print(f"  {'all':15s} {j_err.mean():6.2f} / {j_err.max():6.2f}")
    print(f"our LBS vs Anny's own skinning ({n_lbs} held-out bodies each), mm mean / p99 / max:")
    for pose_name, (mean, p99, mx) in lbs.items():
        print(f"  {pose_name:10s} {mean:6.2f} / {p99:6.2f} / {mx:6.2f}")
    return res


def export(out: Path, names: tuple[str, ...], n_train: int, n_test: int, n_vertices: int,
           n_test_vertices: int, seed: int, do_report: bool) -> None:
    """Build and save the requested models into `out` (and print the held-out report)."""
    import anny as anny_pkg

    anny = anny_model("notoes")
    states = {}
    for k, gender in enumerate(("female", "male")):
        ph = sample_phenotypes(anny, n_train + n_test, gender, seed + k)
        states[gender] = rest_states(anny, ph)

    def split(gender: str, n_tr: int, n_te: int) -> tuple[RestStates, RestStates]:
        genders = ("female", "male") if gender == "neutral" else (gender,)
        per_tr, per_te = n_tr // len(genders), n_te // len(genders)
        parts = [states[g] for g in genders]

        def take(sl):
            return RestStates({k: np.concatenate([p.phenotypes[k][sl] for p in parts]) for k in parts[0].phenotypes},
                              np.concatenate([p.vertices[sl] for p in parts]),
                              np.concatenate([p.bone_heads[sl] for p in parts]),
                              np.concatenate([p.joints[sl] for p in parts]))
        return take(slice(0, per_tr)), take(slice(n_train, n_train + per_te))

    F_anny = anny.get_triangular_faces().numpy().astype(np.int64)
    all_train = np.concatenate([states["female"].vertices[:n_train], states["male"].vertices[:n_train]])
    mean_anny = all_train.mean(0)
    mean_joints = np.concatenate([states["female"].joints[:n_train], states["male"].joints[:n_train]]).mean(0)
    offset = -np.array([mean_joints[0, 0], mean_anny[:, 1].min(), mean_joints[0, 2]])
    means = [mean_anny, states["female"].vertices[:n_train].mean(0), states["male"].vertices[:n_train].mean(0)]
    for gender, V in zip(("neutral", "female", "male"), means):
        check_mesh(V, F_anny, f"anny notoes {gender} mean")
    for name in names:
        n_v = n_test_vertices if name == "test" else n_vertices
        topology, checks = decimate(means, F_anny, n_v)
        gender = "neutral" if name == "test" else name
        train, test = split(gender, n_train, n_test)
        weights = grouped_weights(anny, topology.transfer)
        source = (f"anny {anny_pkg.__version__} topology notoes decimated to {topology.vertices.shape[0]} vertices; "
                  f"{gender} adult shapes (toolkit.body.export_anny)")
        model, explained = build_body_model(train, topology, weights, gender, offset, source)
        rest_check = check_mesh(model.v_template, model.f, f"{name} mean shape")
        model.save(out / f"{name}.npz")
        print(f"wrote {out / f'{name}.npz'} ({(out / f'{name}.npz').stat().st_size / 1e6:.2f} MB); "
              f"mesh checks {checks}, mean-shape volume {rest_check['volume']:.4f} m^3")
        if do_report:
            report(name, model, explained, test, topology, offset, anny)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m toolkit.body.export_anny", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "models")
    parser.add_argument("--models", nargs="+", default=["test", "neutral", "female", "male"],
                        choices=["test", "neutral", "female", "male"])
    parser.add_argument("--n-train", type=int, default=1000, help="training bodies per gender")
    parser.add_argument("--n-test", type=int, default=100, help="held-out bodies per model")
    parser.add_argument("--vertices", type=int, default=7000, help="vertices of the full models")
    parser.add_argument("--test-vertices", type=int, default=1229, help="vertices of the test model")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report", action="store_true", help="print held-out error figures")
    args = parser.parse_args(argv)
    for var in ("ANNY_CACHE_DIR", "WARP_CACHE_PATH"):
        if var not in os.environ:
            print(f"note: {var} is not set; Anny writes its cache in its default location", file=sys.stderr)
    export(args.out, tuple(args.models), args.n_train, args.n_test, args.vertices, args.test_vertices,
           args.seed, args.report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
