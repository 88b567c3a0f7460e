"""Synthetic subjects: gender, shape beta from the prior, personal free-form detail, skin tone,
and the subdivided rest body (region coordinates) that garments are built on."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from toolkit.body.model import BodyModel
from toolkit.geometry import PointIndex
from toolkit.synth.fields import wave_field
from toolkit.synth.mesh import NormalOperator, Subdivision, edge_graph, smooth_vertex_field, subdivide
from toolkit.synth.motion import J
from toolkit.synth.skinning import Skinning, other_rig

ARM_CHAINS = {"left": ("left_shoulder", "left_elbow", "left_wrist", "left_hand"),
              "right": ("right_shoulder", "right_elbow", "right_wrist", "right_hand")}
LEG_CHAINS = {"left": ("left_hip", "left_knee", "left_ankle", "left_foot"),
              "right": ("right_hip", "right_knee", "right_ankle", "right_foot")}
DETAIL_RMS_M = 0.003
DETAIL_WAVELENGTH_M = (0.06, 0.2)
SUBJECT_MODELS = ("in_model", "out_of_model")
BELLY_MM = (5.0, 15.0)
MUSCLE_MM = (4.0, 10.0)
OFF_SPACE_RMS_M = 0.004
OFF_SPACE_WAVELENGTH_M = (0.15, 0.45)
RIG_DIFFUSION = 8
RIG_JOINT_SIGMA_M = 0.008
MUSCLES = {  # (from joint, to joint, fraction along the bone, direction in the rest pose, blob radius m)
    "biceps": (("left_shoulder", "left_elbow"), 0.5, (0, 0, 1), 0.045),
    "triceps": (("left_shoulder", "left_elbow"), 0.45, (0, 0, -1), 0.045),
    "quadriceps": (("left_hip", "left_knee"), 0.5, (0, 0, 1), 0.07),
    "calf": (("left_knee", "left_ankle"), 0.3, (0, 0, -1), 0.05),
    "chest": (("spine3", "neck"), 0.3, (0.6, 0, 0.8), 0.07),
    "buttock": (("pelvis", "left_hip"), 0.8, (0.3, 0, -1), 0.07),
}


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
    skinning: Skinning = field(default_factory=Skinning)


def make_subject(model: BodyModel, name: str, gender: str, rng: np.random.Generator,
                 subject_model: str = "in_model") -> Subject:
    """Draw beta ~ N(0, I) (clipped to +-2.5), a smooth personal detail field (a few mm along the
    normals, zero mean) and a skin tone. An out_of_model subject adds a personal shape the model
    cannot represent (`personal_shape`) and is posed by another rig (`other_rig`)."""
    beta = np.clip(rng.normal(size=model.n_betas), -2.5, 2.5)
    rest = model.rest_shape(beta)
    normals = NormalOperator(model.f, model.n_vertices)(rest)
    field = wave_field(rng, 24, DETAIL_WAVELENGTH_M)(rest)
    field = smooth_vertex_field(model.f, model.n_vertices, field, 2)
    detail = DETAIL_RMS_M * (field - field.mean()) / max(field.std(), 1e-12)
    skin = np.array([rng.uniform(0.02, 0.08), rng.uniform(0.25, 0.55), rng.uniform(0.45, 0.92)])
    subject = Subject(name=name, gender=gender, beta=beta, detail=detail, template=rest + normals * detail[:, None],
                      skin_hsv=skin, seed=int(rng.integers(2**31)))
    if subject_model == "out_of_model":
        subject.template = subject.template + personal_shape(model, rest, normals, rng)
        subject.skinning = other_rig(model, model.J_regress(subject.template), rng, RIG_DIFFUSION,
                                     RIG_JOINT_SIGMA_M)
    return subject


def _blob(rest: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Smooth bump profile (N,) in [0, 1]: exp(-|x - centre|^2 / (2 radius^2))."""
    return np.exp(-np.sum((rest - centre) ** 2, axis=1) / (2 * radius**2))


def personal_shape(model: BodyModel, rest: np.ndarray, normals: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Displacements (N, 3) of a rest body T(beta) (N, 3) with vertex normals (N, 3) that lie outside the
    model's shape space: a belly (BELLY_MM), muscles on both sides (MUSCLE_MM, see MUSCLES), each bump
    kept to its own body part, and a broad field of OFF_SPACE_RMS_M; the component the shape
    coefficients could express is projected out (least squares over shapedirs)."""
    joints = model.J_regress(rest)
    part = np.argmax(model.weights, axis=1)
    torso = np.isin(part, [J[n] for n in ("pelvis", "spine1", "spine2", "spine3")])
    belly_at = joints[J["pelvis"]] + 0.5 * (joints[J["spine2"]] - joints[J["pelvis"]])
    front = rest[torso, 2].max() if torso.any() else belly_at[2]
    amount = _blob(rest, np.array([belly_at[0], belly_at[1], front]), 0.1) * torso * rng.uniform(*BELLY_MM)
    for (a, b), frac, direction, radius in MUSCLES.values():
        mm = rng.uniform(*MUSCLE_MM)
        for side in (1.0, -1.0):
            na, nb = (a, b) if side > 0 else (a.replace("left_", "right_"), b.replace("left_", "right_"))
            d = np.array(direction, dtype=np.float64) * np.array([side, 1, 1])
            centre = joints[J[na]] + frac * (joints[J[nb]] - joints[J[na]]) + radius * d / np.linalg.norm(d)
            own = np.isin(part, [J[na], J[nb]] if na != "spine3" else [J["spine3"], J["spine2"]])
            amount = amount + _blob(rest, centre, radius) * own * mm
    amount = smooth_vertex_field(model.f, model.n_vertices, amount / 1000.0, 4)
    broad = wave_field(rng, 24, OFF_SPACE_WAVELENGTH_M)(rest)
    broad = smooth_vertex_field(model.f, model.n_vertices, broad, 2)
    amount = amount + OFF_SPACE_RMS_M * (broad - broad.mean()) / max(broad.std(), 1e-12)
    D = (normals * amount[:, None]).reshape(-1)
    S = model.shapedirs.reshape(-1, model.n_betas)
    coef = np.linalg.lstsq(S, D, rcond=None)[0]
    return (D - S @ coef).reshape(-1, 3)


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
