"""Garments as surfaces around the body: pieces that push the subdivided body out along smoothed
normals by a thickness field (tight at collars, cuffs and waistbands, loose elsewhere) plus
wrinkles that change over time and lag the motion, and tubes (skirts, coat tails) that bridge
the legs.

Labels: 0 skin, 1 upper garment, 2 lower garment, 3 further garments (socks, a second layer).
Codes beyond the kinds' own (MINIMAL): `minimal` (no clothing) and `underwear` (briefs and ankle
socks, a bra for women).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolkit.synth.fields import WaveField, wave_field
from toolkit.synth.mesh import NormalOperator, adjacency, distance_from, independent_set
from toolkit.synth.motion import J
from toolkit.synth.subject import Rig, Subject

GARMENTS = {"buff": ("shortlong", "shortshort"), "inria": ("wide", "layered")}
MINIMAL = ("minimal", "underwear")
MIN_THICKNESS_M = 0.003
LAYER_GAP_M = 0.004
LAG_TAU_S = 0.06
TUBE_OVERLAP_M = 0.04


@dataclass
class Piece:
    """A garment piece on the body: region mask (Nf,), label, thickness (Nf,) in metres at rest,
    looseness (Nf,) in [0, 1] (wrinkle amplitude and lag), colour HSV (3,), stripe colour or None."""

    name: str
    label: int
    mask: np.ndarray
    thickness: np.ndarray
    looseness: np.ndarray
    hsv: np.ndarray
    stripes: np.ndarray | None = None


@dataclass
class Tube:
    """A free surface hanging around the hips (skirt, coat tails): top/bottom heights relative to the
    pelvis joint (m), minimum clearance over what it covers (m), flare (radius gain per metre of
    drop), folds (count, amplitude in m), grid (rings, segments), colour HSV."""

    name: str
    label: int
    top: float
    bottom: float
    margin: float
    flare: float
    n_folds: int
    fold_amp: float
    rings: int
    segments: int
    hsv: np.ndarray

    def faces(self) -> np.ndarray:
        """Triangles (2 (rings-1) segments, 3) of the ring grid, outward facing, closed around."""
        r, s = np.meshgrid(np.arange(self.rings - 1), np.arange(self.segments), indexing="ij")
        a = r * self.segments + s
        b = r * self.segments + (s + 1) % self.segments
        c, d = a + self.segments, b + self.segments
        return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])


@dataclass
class Outfit:
    """What one subject wears in one sequence: pieces (inner to outer), tubes, and their combined rest
    fields over the fine body: thickness (Nf,), label (Nf,), looseness (Nf,), albedo HSV (Nf, 3)."""

    code: str
    pieces: list[Piece]
    tubes: list[Tube]
    thickness: np.ndarray
    label: np.ndarray
    looseness: np.ndarray
    albedo: np.ndarray
    wrinkles: WaveField
    tube_wrinkles: WaveField
    fold_phase: np.ndarray = field(default_factory=lambda: np.zeros(24))
    folds: list = field(default_factory=list)
    topology: dict = field(default_factory=dict)


def _known(u: np.ndarray) -> np.ndarray:
    return ~np.isnan(u)


def _below(u: np.ndarray, limit: float) -> np.ndarray:
    """u < limit where u is known (NaN -> False)."""
    return np.nan_to_num(u, nan=np.inf) < limit


def _above(u: np.ndarray, limit: float) -> np.ndarray:
    """u > limit where u is known (NaN -> False)."""
    return np.nan_to_num(u, nan=-np.inf) > limit


def _waist_y(rig: Rig) -> float:
    j = rig.joints
    return float(j[J["pelvis"], 1] + 0.6 * (j[J["spine1"], 1] - j[J["pelvis"], 1]))


def shirt_region(rig: Rig, sleeve_end: float, hem_drop: float) -> np.ndarray:
    """Torso from a crew collar down to `hem_drop` m below the pelvis joint, sleeves to arm coordinate
    `sleeve_end` (0.5 = mid upper arm, 1.9 = near the wrist)."""
    x, y, z = rig.rest.T
    neck = rig.joints[J["neck"]]
    collar = neck[1] - 0.03 - 0.05 * np.clip((z - neck[2]) / 0.06, 0, 1)
    near_neck = np.hypot(x - neck[0], (z - neck[2]) * 1.3) < 0.085
    arm = _known(rig.arm_u)
    return (~rig.head & ~(near_neck & (y > collar)) & (y > rig.joints[J["pelvis"], 1] - hem_drop)
            & (~arm | _below(rig.arm_u, sleeve_end)))


def trousers_region(rig: Rig, leg_end: float) -> np.ndarray:
    """Hips from the waistband down the legs to leg coordinate `leg_end` (0.5 mid thigh, 1.93 ankle)."""
    y = rig.rest[:, 1]
    leg = _known(rig.leg_u)
    return ~rig.head & ~_known(rig.arm_u) & (y < _waist_y(rig)) & (~leg | _below(rig.leg_u, leg_end))


def briefs_region(rig: Rig, rise: float, leg_end: float) -> np.ndarray:
    """Hips from `rise` m above the pelvis joint down to leg coordinate `leg_end` (0.1: the groin)."""
    y = rig.rest[:, 1]
    leg = _known(rig.leg_u)
    return (~rig.head & ~_known(rig.arm_u) & (y < rig.joints[J["pelvis"], 1] + rise)
            & (~leg | _below(rig.leg_u, leg_end)))


def bra_region(rig: Rig) -> np.ndarray:
    """A band around the chest between the armpits' height and 12 cm below, no sleeves."""
    y = rig.rest[:, 1]
    top = rig.joints[J["spine3"], 1] + 0.04
    return ~rig.head & ~_known(rig.arm_u) & (y < top) & (y > top - 0.12)


def socks_region(rig: Rig, start: float) -> np.ndarray:
    """Feet and calves below leg coordinate `start`."""
    return _above(rig.leg_u, start)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, 1)
    return x * x * (3 - 2 * x)


def piece_thickness(rig: Rig, mask: np.ndarray, edge: float, loose: np.ndarray, ramp: float,
                    rng: np.random.Generator, tight_above: float = -np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Thickness (Nf,) m rising from `edge` at the region's boundary with bare skin (boundary points
    above height `tight_above` only) to `loose` (Nf,) over a graph distance `ramp`, modulated by a
    smooth random field; and looseness (Nf,) in [0, 1]."""
    g = rig.graph.tocoo()
    cross = mask[g.row] & ~mask[g.col]
    sources = np.zeros(rig.n_fine, bool)
    sources[g.row[cross]] = True
    sources &= rig.rest[:, 1] > tight_above
    d = distance_from(rig.graph, sources, ramp)
    vary = 1 + 0.3 * np.tanh(wave_field(rng, 12, (0.15, 0.45))(rig.rest))
    target = np.maximum(loose * vary, edge)
    t = edge + (target - edge) * _smoothstep(d / ramp)
    span = max(float(np.max(target[mask], initial=edge)) - edge, 1e-6)
    return np.where(mask, t, 0.0), np.where(mask, (t - edge) / span, 0.0)


def _garment_hsv(rng: np.random.Generator, skin: np.ndarray, skin_like: bool) -> np.ndarray:
    """A garment colour: close to the skin tone for the hard case, else well away from it."""
    if skin_like:
        return np.clip(skin + rng.normal(0, [0.01, 0.04, 0.05]), [0, 0.05, 0.1], [1, 1, 1])
    while True:
        hsv = np.array([rng.uniform(0, 1), rng.uniform(0.0, 0.85), rng.uniform(0.15, 0.95)])
        hue_gap = min(abs(hsv[0] - skin[0]), 1 - abs(hsv[0] - skin[0]))
        if hue_gap > 0.12 or hsv[1] < 0.12 or abs(hsv[2] - skin[2]) > 0.35:
            return hsv


def _pieces(code: str, rig: Rig, subject: Subject, rng: np.random.Generator,
            skin_like: bool) -> tuple[list[Piece], list[Tube]]:
    """The pieces and tubes of a garment code (inner to outer)."""
    jy = rig.joints[:, 1]
    pel = jy[J["pelvis"]]
    waist = _waist_y(rig) - pel
    knee = jy[J["left_knee"]] - pel
    calf = np.interp(np.nan_to_num(rig.leg_u), [0.0, 0.8, 1.4, 2.0], [0.0, 0.0, 1.0, 1.0])
    skin = subject.skin_hsv
    col = lambda like=False: _garment_hsv(rng, skin, like)  # noqa: E731

    def piece(name, label, mask, edge, loose, ramp=0.06, tight_above=-np.inf, hsv=None, stripes=None):
        loose = np.broadcast_to(np.asarray(loose, dtype=np.float64), mask.shape)
        t, lo = piece_thickness(rig, mask, edge, loose, ramp, rng, tight_above)
        return Piece(name, label, mask, t, lo, col() if hsv is None else hsv, stripes)

    if code == "minimal":
        return [], []
    upper_hsv = col(skin_like)
    if code == "underwear":
        pieces = [piece("briefs", 2, briefs_region(rig, 0.06, 0.12), 0.002, 0.003, ramp=0.03),
                  piece("socks", 3, socks_region(rig, 1.75), 0.002, 0.002, ramp=0.03)]
        if subject.gender == "female":
            pieces.insert(1, piece("bra", 1, bra_region(rig), 0.002, 0.004, ramp=0.03, hsv=upper_hsv))
        return pieces, []
    if code == "shortlong":
        trousers = trousers_region(rig, 1.93)
        return [piece("trousers", 2, trousers, 0.003, 0.012 + 0.012 * calf),
                piece("tshirt", 1, shirt_region(rig, 0.45, 0.05), 0.004,
                      np.where(_known(rig.arm_u), 0.014, 0.022), hsv=upper_hsv)], []
    if code == "shortshort":
        return [piece("shorts", 2, trousers_region(rig, 0.5), 0.004, 0.022),
                piece("shirt", 1, shirt_region(rig, 0.42, 0.04), 0.004, 0.018, hsv=upper_hsv, stripes=col()),
                piece("socks", 3, socks_region(rig, 1.55), 0.003, 0.003)], []
    if code == "wide" and subject.gender == "female":
        skirt = Tube("skirt", 2, waist + 0.02, knee - 0.06, 0.008, rng.uniform(0.12, 0.3), int(rng.integers(9, 15)),
                     rng.uniform(0.006, 0.012), 0, 0, col())
        return [piece("underskirt", 2, trousers_region(rig, 0.9), 0.003, 0.006, hsv=skirt.hsv),
                piece("blouse", 1, shirt_region(rig, 0.6, 0.0), 0.004,
                      np.where(_known(rig.arm_u), 0.025, 0.038), hsv=upper_hsv)], [skirt]
    if code == "wide":
        wide = np.where(_known(rig.leg_u), 0.05 + 0.045 * calf, 0.02)
        return [piece("wide_trousers", 2, trousers_region(rig, 1.97), 0.004, wide, ramp=0.12, tight_above=pel + 0.02),
                piece("loose_shirt", 1, shirt_region(rig, 1.0, 0.06), 0.004,
                      np.where(_known(rig.arm_u), 0.03, 0.04), hsv=upper_hsv)], []
    if code == "layered":
        x, y, z = rig.rest.T
        spine = rig.joints[J["spine3"]]
        opening = ((np.abs(x) < 0.03 + 0.07 * np.clip((y - _waist_y(rig)) / 0.4, 0, 1))
                   & (z > spine[2]) & (y > _waist_y(rig) - 0.02))
        coat = shirt_region(rig, 1.85, -(waist - 0.03)) & ~opening
        tails = Tube("coat_tails", 3, waist + 0.01, -0.28, 0.01, rng.uniform(0.05, 0.15), int(rng.integers(6, 10)),
                     rng.uniform(0.004, 0.008), 0, 0, col())
        return [piece("trousers", 2, trousers_region(rig, 1.93), 0.003, 0.012 + 0.01 * calf),
                piece("tshirt", 1, shirt_region(rig, 0.45, 0.05), 0.004, 0.014, hsv=upper_hsv),
                piece("coat", 3, coat, 0.008, np.where(_known(rig.arm_u), 0.03, 0.035), hsv=tails.hsv)], [tails]
    raise ValueError(f"unknown synthetic garment {code!r}; choose from "
                     f"{', '.join(GARMENTS['buff'] + GARMENTS['inria'] + MINIMAL)}")


def make_outfit(code: str, rig: Rig, subject: Subject, rng: np.random.Generator, skin_like: bool = False) -> Outfit:
    """Build the garment code's pieces and tubes for a subject and combine them over the body."""
    pieces, tubes = _pieces(code, rig, subject, rng, skin_like)
    n = rig.n_fine
    thick, label, loose = np.zeros(n), np.zeros(n, np.int64), np.zeros(n)
    skin_var = 1 + 0.04 * np.tanh(wave_field(rng, 10, (0.1, 0.3))(rig.rest))
    albedo = np.tile(subject.skin_hsv, (n, 1))
    albedo[:, 2] *= skin_var
    for p in pieces:
        m = p.mask
        t = np.where(label > 0, np.maximum(p.thickness, thick + LAYER_GAP_M), p.thickness)
        if p.label == 2:
            t = np.minimum(t, np.maximum(0.45 * rig.leg_gap, MIN_THICKNESS_M))
        thick[m], label[m], loose[m] = t[m], p.label, p.looseness[m]
        hsv = np.tile(p.hsv, (n, 1))
        if p.stripes is not None:
            stripe = np.sin(2 * np.pi * rig.rest[:, 1] / 0.09) > 0.3
            hsv[stripe] = p.stripes
        albedo[m] = hsv[m]
    e = np.median(np.linalg.norm(rig.rest[rig.faces[:, 0]] - rig.rest[rig.faces[:, 1]], axis=1))
    for tb in tubes:
        pelvis = rig.joints[J["pelvis"]]
        band = (rig.rest[:, 1] < pelvis[1] + tb.top) & (rig.rest[:, 1] > pelvis[1] + tb.bottom) & ~_known(rig.arm_u)
        pts = rig.rest[band]
        radius = np.percentile(np.linalg.norm((pts - pelvis)[:, [0, 2]], axis=1), 95) if pts.size else 0.2
        tb.rings = max(4, int(np.ceil((tb.top - tb.bottom) / e)) + 1)
        tb.segments = max(16, int(np.ceil(2 * np.pi * (radius + 0.05) / e)))
    return Outfit(code=code, pieces=pieces, tubes=tubes, thickness=thick, label=label, looseness=loose,
                  albedo=albedo, wrinkles=wave_field(rng, 16, (0.05, 0.16), speed=3.0),
                  tube_wrinkles=wave_field(rng, 8, (0.08, 0.25), speed=2.0),
                  fold_phase=rng.uniform(0, 2 * np.pi, 24), folds=fold_basis(rig))


@dataclass
class Surface:
    """The clothed person at one instant: vertices (V, 3) (column-major; the subdivided body's, then the
    tubes'), faces (M, 3), unit normals (V, 3), labels (V,), albedo HSV (V, 3), hidden (V,) bool
    (covered by a tube, never scanned), and its fixed topology."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    albedo: np.ndarray
    hidden: np.ndarray
    topology: "Topology"


@dataclass
class Topology:
    """What stays fixed over a sequence for a clothed surface of N vertices (the body's fine vertices,
    then the tubes'): faces (M, 3) (column-major), labels (N,), albedo HSV (N, 3), its vertex-normal
    operator, adjacency (N, N) sparse 0/1 edges, a coarse occluder (faces (Mc, 3) over the same
    vertices: the base body's triangles and the tubes), anchors (N, 3) the occluder vertices each
    vertex is interpolated from (its own neighbourhood on the occluder) and probe (N,) bool a maximal
    independent set of the vertices (their visibility is cast, their neighbours mostly vote)."""

    faces: np.ndarray
    labels: np.ndarray
    albedo: np.ndarray
    normals: NormalOperator
    adjacency: object
    occluder_faces: np.ndarray
    anchors: np.ndarray
    probe: np.ndarray


def surface_topology(rig: Rig, outfit: Outfit, tube_sizes: list[int]) -> Topology:
    """The fixed parts of an outfit's clothed surface whose tubes have tube_sizes vertices each."""
    n_vertices = rig.n_fine + sum(tube_sizes)
    starts = np.cumsum([rig.n_fine] + tube_sizes[:-1])
    tube_faces = [tb.faces() + start for tb, start in zip(outfit.tubes, starts)]
    faces = np.asfortranarray(np.concatenate([rig.faces] + tube_faces)) if tube_faces else rig.faces
    tube_v = np.arange(rig.n_fine, n_vertices)
    adj = adjacency(faces, n_vertices)
    return Topology(
        faces=faces,
        labels=np.concatenate([outfit.label] + [np.full(k, tb.label) for tb, k in zip(outfit.tubes, tube_sizes)]),
        albedo=np.concatenate([outfit.albedo] + [np.tile(tb.hsv, (k, 1)) for tb, k in zip(outfit.tubes, tube_sizes)]),
        normals=NormalOperator(faces, n_vertices) if tube_faces else rig.fine_normals, adjacency=adj,
        occluder_faces=np.concatenate([rig.sub.coarse_faces] + tube_faces),
        anchors=np.concatenate([rig.sub.anchors, np.repeat(tube_v[:, None], 3, axis=1)]),
        probe=independent_set(adj))


FOLD_JOINTS = ("left_elbow", "right_elbow", "left_knee", "right_knee")
FOLD_WAVELENGTH_M = 0.035
FOLD_AMP_M = 0.004
FOLD_WINDOW_M = 0.06


def fold_basis(rig: Rig) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Per fold joint: (joint index, vertex indices near it, their weight (a window along the limb
    centred on the joint), ring phase)."""
    out = []
    for joint in FOLD_JOINTS:
        j = J[joint]
        along = rig.arm_m if "elbow" in joint else rig.leg_m
        at_joint = np.linalg.norm(rig.joints[j] - rig.joints[rig_parent(joint)])
        window = np.exp(-((np.nan_to_num(along, nan=-1.0) - at_joint) / FOLD_WINDOW_M) ** 2)
        idx = np.flatnonzero(window > 0.05)
        out.append((j, idx, window[idx], 2 * np.pi * np.nan_to_num(along[idx]) / FOLD_WAVELENGTH_M))
    return out


def rig_parent(joint: str) -> int:
    """The joint one up the limb chain (shoulder for an elbow, hip for a knee)."""
    return J[joint.replace("elbow", "shoulder").replace("knee", "hip")]


def _fold_field(rig: Rig, outfit: Outfit, pose: np.ndarray) -> np.ndarray:
    """Compression folds (Nf,) m: rings around elbows and knees whose amplitude grows with the bend."""
    out = np.zeros(rig.n_fine)
    for j, idx, w, phase in outfit.folds:
        bend = min(float(np.linalg.norm(pose[j])), 1.5)
        out[idx] += FOLD_AMP_M * bend * w * np.sin(phase + outfit.fold_phase[j])
    return out


def _tube_surface(tb: Tube, outfit: Outfit, cover: np.ndarray, center: np.ndarray, pelvis_y: float,
                  t: float, spin_rate: float) -> np.ndarray:
    """Tube vertices (rings segments, 3) enclosing the points `cover` (P, 3) of its height band, hanging
    around the vertical axis through `center` (3,) with flare, spin flare and moving folds."""
    y_top, y_bot = pelvis_y + tb.top, pelvis_y + tb.bottom
    rings_c, seg_c = 16, 64
    rel = cover - center
    th = np.arctan2(rel[:, 2], rel[:, 0])
    r = np.hypot(rel[:, 0], rel[:, 2])
    ring = np.clip(((y_top - cover[:, 1]) / (y_top - y_bot) * (rings_c - 1)).round().astype(np.int64), 0, rings_c - 1)
    sb = ((th + np.pi) / (2 * np.pi) * seg_c).astype(np.int64) % seg_c
    hull = np.zeros(rings_c * seg_c)
    np.maximum.at(hull, ring * seg_c + sb, r)
    hull = hull.reshape(rings_c, seg_c)
    hull[:-1] = np.maximum(hull[:-1], hull[1:])
    hull = np.maximum.accumulate(hull, axis=0)
    hull = np.max(np.stack([np.roll(hull, k, axis=1) for k in range(-3, 4)]), axis=0)
    kern = np.exp(-0.5 * (np.arange(-6, 7) / 3.0) ** 2)
    kern /= kern.sum()
    smooth = sum(w * np.roll(hull, k, axis=1) for k, w in zip(range(-6, 7), kern))
    hull = np.maximum(smooth, hull) + tb.margin
    u = np.linspace(0, rings_c - 1, tb.rings)
    ang = np.arange(tb.segments) / tb.segments * 2 * np.pi - np.pi
    col = (ang + np.pi) / (2 * np.pi) * seg_c - 0.5
    h_cols = np.stack([np.interp(col, np.arange(-1, seg_c + 1), np.concatenate([[row[-1]], row, [row[0]]]))
                       for row in hull])
    radius = np.stack([np.interp(u, np.arange(rings_c), h_cols[:, k]) for k in range(tb.segments)], axis=1)
    drop = np.linspace(0, y_top - y_bot, tb.rings)[:, None]
    radius = radius + tb.flare * drop + 0.02 * min(spin_rate ** 2, 9.0) * drop
    folds = tb.fold_amp * np.sin(tb.n_folds * ang[None, :] + 1.5 * t + 3 * drop) * np.clip(drop / 0.1, 0, 1)
    ring_y = np.broadcast_to(np.linspace(y_top, y_bot, tb.rings)[:, None], radius.shape)
    grid = np.stack([np.cos(ang)[None] * np.ones_like(radius), np.zeros_like(radius), np.sin(ang)[None] * np.ones_like(radius)], -1)
    pts = center + grid * (radius + np.abs(folds))[..., None]
    pts[..., 1] = ring_y
    noise = outfit.tube_wrinkles(pts.reshape(-1, 3) - center, t).reshape(radius.shape) * 0.002
    pts = pts + grid * noise[..., None]
    return pts.reshape(-1, 3)


def clothed_surface(rig: Rig, outfit: Outfit, posed_base: np.ndarray, lagged_base: np.ndarray,
                    pose: np.ndarray, pelvis: np.ndarray, lagged_pelvis: np.ndarray, t: float,
                    spin_rate: float) -> Surface:
    """The clothed surface at time t (s) from the posed base body (Nb, 3), its lagged copy (Nb, 3), the
    pose (24, 3) and the posed (and lagged) pelvis joint (3,)."""
    nb = rig.base_normals(posed_base)
    wrinkle = np.tanh(outfit.wrinkles(rig.base_rest, t))
    base = np.vstack([posed_base.T, nb.T, (lagged_base - posed_base).T, wrinkle[None]])
    fine = np.stack([rig.sub.S @ row for row in base])
    body, n, lag = fine[0:3], fine[3:6], fine[6:9]
    n /= np.maximum(np.sqrt((n * n).sum(axis=0)), 1e-12)
    h = outfit.thickness + (0.2 * outfit.looseness * outfit.thickness) * fine[9] \
        + _fold_field(rig, outfit, pose) * (0.3 + 0.7 * outfit.looseness)
    h = np.where(outfit.label > 0, np.maximum(h, np.minimum(outfit.thickness, MIN_THICKNESS_M)), 0.0)
    lag -= (lag * n).sum(axis=0) * n
    size = np.sqrt((lag * lag).sum(axis=0)) * outfit.looseness
    lag *= outfit.looseness * np.minimum(size, 0.5 * h) / np.maximum(size, 1e-12)
    verts = (body + n * h + lag).T
    hidden = np.zeros(rig.n_fine, bool)
    parts = [verts]
    for tb in outfit.tubes:
        y = verts[:, 1]
        band = ~_known(rig.arm_u) & (y <= pelvis[1] + tb.top) & (y >= pelvis[1] + tb.bottom - 0.01)
        parts.append(_tube_surface(tb, outfit, verts[band], lagged_pelvis, pelvis[1], t, spin_rate))
        hidden |= band & (y < pelvis[1] + tb.top - TUBE_OVERLAP_M) & (y > pelvis[1] + tb.bottom)
    V = np.concatenate(parts) if len(parts) > 1 else verts
    if V.shape[0] not in outfit.topology:
        outfit.topology[V.shape[0]] = surface_topology(rig, outfit, [p.shape[0] for p in parts[1:]])
    topo = outfit.topology[V.shape[0]]
    hidden_all = np.zeros(V.shape[0], bool)
    hidden_all[:rig.n_fine] = hidden
    return Surface(vertices=V, faces=topo.faces, normals=topo.normals(V), labels=topo.labels, albedo=topo.albedo,
                   hidden=hidden_all, topology=topo)
