"""Synthetic subjects: gender, shape beta from the prior, personal free-form detail, skin tone,
and the subdivided rest body (region coordinates) that garments are built on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from toolkit.body.model import BodyModel
from toolkit.geometry import PointIndex
from toolkit.synth.fields import wave_field
from toolkit.synth.mesh import NormalOperator, Subdivision, edge_graph, smooth_vertex_field, subdivide
from toolkit.synth.motion import J

ARM_CHAINS = {"left": ("left_shoulder", "left_elbow", "left_wrist", "left_hand"),
              "right": ("right_shoulder", "right_elbow", "right_wrist", "right_hand")}
LEG_CHAINS = {"left": ("left_hip", "left_knee", "left_ankle", "left_foot"),
              "right": ("right_hip", "right_knee", "right_ankle", "right_foot")}
DETAIL_RMS_M = 0.003
DETAIL_WAVELENGTH_M = (0.06, 0.2)


@dataclass
class Subject:
    """One synthetic person: beta (B,), detail (N,) normal displacement (m) added to T(beta),
    template (N, 3) = the personal rest body (ground truth), skin HSV (3,)."""

    name: str
    gender: str
    beta: np.ndarray
    detail: np.ndarray
    template: np.ndarray
    skin_hsv: np.ndarray
    seed: int


def make_subject(model: BodyModel, name: str, gender: str, rng: np.random.Generator) -> Subject:
    """Draw beta ~ N(0, I) (clipped to +-2.5), a smooth personal detail field (a few mm along the
    normals, zero mean) and a skin tone."""
    beta = np.clip(rng.normal(size=model.n_betas), -2.5, 2.5)
    rest = model.rest_shape(beta)
    normals = NormalOperator(model.f, model.n_vertices)(rest)
    field = wave_field(rng, 24, DETAIL_WAVELENGTH_M)(rest)
    field = smooth_vertex_field(model.f, model.n_vertices, field, 2)
    detail = DETAIL_RMS_M * (field - field.mean()) / max(field.std(), 1e-12)
    skin = np.array([rng.uniform(0.02, 0.08), rng.uniform(0.25, 0.55), rng.uniform(0.45, 0.92)])
    return Subject(name=name, gender=gender, beta=beta, detail=detail, template=rest + normals * detail[:, None],
                   skin_hsv=skin, seed=int(rng.integers(2**31)))


def _chain_coordinate(points: np.ndarray, chain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position along a joint polyline (K, 3): (coordinate (N,) = segment index + fraction, distance along
    the chain in metres (N,)); the first segment extends backwards past its start."""
    a, b = chain[:-1], chain[1:]
    ab = b - a
    L = np.einsum("sk,sk->s", ab, ab)
    tau = np.einsum("nsk,sk->ns", points[:, None, :] - a[None], ab) / L
    lo = np.zeros(a.shape[0])
    lo[0] = -np.inf
    tau = np.clip(tau, lo, 1.0)
    closest = a[None] + tau[:, :, None] * ab[None]
    d = np.linalg.norm(points[:, None, :] - closest, axis=2)
    seg = d.argmin(axis=1)
    frac = tau[np.arange(points.shape[0]), seg]
    lengths = np.sqrt(L)
    start = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    return seg + frac, start[seg] + frac * lengths[seg]


@dataclass
class Rig:
    """A subject's subdivided rest body with the coordinates garments are defined in.

    sub: subdivision (fine vertices = sub.S @ base); base_rest (Nb, 3) and rest (Nf, 3) rest vertices; joints (24, 3)
    rest joints J(beta); arm_u, leg_u (Nf,) chain coordinates (0 at shoulder/hip,
    1 elbow/knee, 2 wrist/ankle, 3 hand/foot; NaN off the limb), arm_m, leg_m (Nf,) metres along
    the chain; side (Nf,) +1 left, -1 right, 0 trunk; head, hands, feet (Nf,) bool; leg_gap (Nf,)
    distance from a leg vertex to the other leg (m, inf elsewhere); graph (Nf, Nf) edge lengths."""

    sub: Subdivision
    base_rest: np.ndarray
    rest: np.ndarray
    joints: np.ndarray
    arm_u: np.ndarray
    leg_u: np.ndarray
    arm_m: np.ndarray
    leg_m: np.ndarray
    side: np.ndarray
    head: np.ndarray
    hands: np.ndarray
    feet: np.ndarray
    leg_gap: np.ndarray
    graph: object
    base_normals: NormalOperator
    fine_normals: NormalOperator

    @property
    def n_fine(self) -> int:
        return self.rest.shape[0]

    @property
    def faces(self) -> np.ndarray:
        return self.sub.faces


def build_rig(model: BodyModel, subject: Subject, level: int) -> Rig:
    """Subdivide the subject's rest body `level`-fold and compute its region coordinates."""
    sub = subdivide(model.f, model.n_vertices, level)
    rest = sub.S @ subject.template
    joints = model.rest_joints(subject.beta)
    W = np.asarray(sub.S @ model.weights)
    nf = rest.shape[0]
    arm_u, leg_u = np.full(nf, np.nan), np.full(nf, np.nan)
    arm_m, leg_m = np.full(nf, np.nan), np.full(nf, np.nan)
    side = np.zeros(nf)
    for chains, u_out, m_out in ((ARM_CHAINS, arm_u, arm_m), (LEG_CHAINS, leg_u, leg_m)):
        for s, names in chains.items():
            idx = [J[n] for n in names]
            member = W[:, idx].sum(axis=1) > 0.5
            u, m = _chain_coordinate(rest[member], joints[idx])
            u_out[member], m_out[member] = u, m
            side[member] = 1.0 if s == "left" else -1.0
    head = W[:, [J["neck"], J["head"]]].sum(axis=1) > 0.5
    hands = W[:, [J["left_wrist"], J["right_wrist"], J["left_hand"], J["right_hand"]]].sum(axis=1) > 0.5
    feet = W[:, [J["left_ankle"], J["right_ankle"], J["left_foot"], J["right_foot"]]].sum(axis=1) > 0.5
    leg_gap = np.full(nf, np.inf)
    legs = ~np.isnan(leg_u)
    for s in (1.0, -1.0):
        mine, other = legs & (side == s), legs & (side == -s)
        if mine.any() and other.any():
            leg_gap[mine] = PointIndex(rest[other]).nearest(rest[mine])[0]
    return Rig(sub=sub, base_rest=subject.template, rest=rest, joints=joints, arm_u=arm_u, leg_u=leg_u, arm_m=arm_m,
               leg_m=leg_m, side=side, head=head, hands=hands, feet=feet, leg_gap=leg_gap,
               graph=edge_graph(rest, sub.faces), base_normals=NormalOperator(model.f, model.n_vertices),
               fine_normals=NormalOperator(sub.faces, nf))
