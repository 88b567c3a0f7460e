"""The simulated scanner: what cameras around the capture volume see of the clothed surface, with
holes (soles, armpits, crotch, top of head, random patches), varying density, noise and shading."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.geometry import RayScene
from toolkit.synth.fields import WaveField, wave_field
from toolkit.synth.garments import Surface
from toolkit.synth.mesh import cluster_vertices
from toolkit.synth.motion import J
from toolkit.synth.subject import Rig

CAMERA_RADIUS_M = 3.2
CAMERA_HEIGHTS_M = (0.6, 1.6)
MIN_COS = 0.12
VISIBLE_EPS_M = 0.003
LIGHTS = np.array([[0.4, 0.6, 0.7], [-0.6, 0.3, 0.5], [0.0, 0.2, -1.0]])
LIGHT_WEIGHTS = np.array([0.55, 0.3, 0.25])


@dataclass
class ScannerSettings:
    """Scanner parameters: noise_m (normal noise sigma, m), cell_m (clustering cell, m, 0 = none),
    patch_cell_m (larger cell in low-density patches), colour (bool), n_patches (max random holes a
    frame), cameras (K, 3) positions (m)."""

    noise_m: float = 0.001
    cell_m: float = 0.0
    patch_cell_m: float = 0.0
    colour: bool = True
    n_patches: int = 6
    cameras: np.ndarray | None = None


def ring_cameras(n_around: int = 8, rng: np.random.Generator | None = None) -> np.ndarray:
    """Camera positions (2 n_around, 3): rings at two heights around the capture volume's centre."""
    off = 0.0 if rng is None else rng.uniform(0, 2 * np.pi / n_around)
    cams = []
    for i, h in enumerate(CAMERA_HEIGHTS_M):
        a = off + (np.arange(n_around) + 0.5 * i) * 2 * np.pi / n_around
        cams.append(np.stack([CAMERA_RADIUS_M * np.sin(a), np.full(n_around, h), CAMERA_RADIUS_M * np.cos(a)], 1))
    return np.concatenate(cams)


def _cast_visible(V: np.ndarray, n: np.ndarray, occluder: RayScene, own: tuple[np.ndarray, np.ndarray],
                  cameras: np.ndarray, idx: np.ndarray, rounds: int) -> np.ndarray:
    """Which of the vertices idx (K,) are seen: each is tried against its best-facing camera first,
    then the next best, `rounds` times; a ray is clear when it first meets the occluder no nearer
    than VISIBLE_EPS_M before the vertex or on the vertex's own neighbourhood there (own = occluder
    faces (Mc, 3), anchors (N, 3)). Returns (K,) bool."""
    faces, anchors = own
    v, nv = V[idx].astype(np.float32), n[idx].astype(np.float32)
    cams = cameras.astype(np.float32)
    rel_sq = np.einsum("nk,nk->n", v, v)[:, None] - 2 * v @ cams.T + np.einsum("kc,kc->k", cams, cams)[None]
    cos = (nv @ cams.T - np.einsum("nk,nk->n", v, nv)[:, None]) / np.sqrt(np.maximum(rel_sq, 1e-12))
    seen = np.zeros(idx.size, bool)
    todo = np.arange(idx.size)
    for _ in range(min(rounds, cameras.shape[0])):
        c = cos[todo]
        cam = np.argmax(c, axis=1)
        ok = c[np.arange(todo.size), cam] > MIN_COS
        todo, cam = todo[ok], cam[ok]
        if todo.size == 0:
            break
        origin = cameras[cam]
        d = V[idx[todo]] - origin
        dist = np.sqrt(np.einsum("nk,nk->n", d, d))
        hits = occluder.cast(origin, d / dist[:, None])
        clear = hits.t_hit >= dist - VISIBLE_EPS_M
        short = np.flatnonzero(~clear & (hits.face >= 0))
        near = faces[hits.face[short]][:, :, None] == anchors[idx[todo[short]]][:, None, :]
        clear[short[near.any(axis=(1, 2))]] = True
        seen[todo[clear]] = True
        cos[todo, cam] = -1.0
        todo = todo[~clear]
    return seen


def visible(surface: Surface, cameras: np.ndarray, candidates: np.ndarray, rounds: int = 3) -> np.ndarray:
    """Vertices (V,) bool seen by a camera that they face (cos > MIN_COS) with nothing in between.
    Occlusion is tested against the coarse occluder of the surface's topology (the base body's
    triangles through the same vertices, and the tubes), which is much cheaper to build than the
    full surface. Rays are cast for the topology's probes (an independent set, about a quarter of
    the vertices); the others take the verdict of their probed neighbours when these agree, and are
    cast themselves where they disagree or are missing (visibility boundaries, hole edges)."""
    V, n, topo = surface.vertices, surface.normals, surface.topology
    A = topo.adjacency
    scene = RayScene(V, topo.occluder_faces)
    own = (topo.occluder_faces, topo.anchors)
    probe = candidates & topo.probe
    seen = np.zeros(V.shape[0], bool)
    pidx = np.flatnonzero(probe)
    seen[pidx] = _cast_visible(V, n, scene, own, cameras, pidx, rounds)
    tested = A @ probe.astype(np.float32)
    vis = A @ seen.astype(np.float32)
    rest = candidates & ~probe
    seen |= rest & (tested > 0) & (vis == tested)
    unsure = np.flatnonzero(rest & ((tested == 0) | ((vis > 0) & (vis < tested))))
    seen[unsure] = _cast_visible(V, n, scene, own, cameras, unsure, rounds)
    return seen


@dataclass
class HoleModel:
    """Fixed hole regions of a subject's fine body (armpits, crotch) and a patch field for
    time-varying holes."""

    static: np.ndarray
    patches: WaveField
    patch_basis: tuple


def hole_model(rig: Rig, rng: np.random.Generator) -> HoleModel:
    """Armpit and crotch discs on the rest body (radius 4-6 cm)."""
    j = rig.joints
    centers = [j[J["left_shoulder"]] + [-0.02, -0.07, -0.01], j[J["right_shoulder"]] + [0.02, -0.07, -0.01],
               0.5 * (j[J["left_hip"]] + j[J["right_hip"]]) + [0.0, -0.07, 0.0]]
    static = np.zeros(rig.n_fine, bool)
    for c in centers:
        static |= np.linalg.norm(rig.rest - c, axis=1) < rng.uniform(0.04, 0.06)
    patches = wave_field(rng, 6, (0.3, 0.6), speed=1.0)
    return HoleModel(static=static, patches=patches,
                     patch_basis=tuple(b.astype(np.float32) for b in patches.basis(rig.rest)))


def holes(surface: Surface, rig: Rig, model: HoleModel, rng: np.random.Generator, n_patches: int) -> np.ndarray:
    """Vertices (V,) bool removed as holes this frame: soles, top of head, armpits, crotch, patches."""
    V, n = surface.vertices, surface.normals
    out = np.zeros(V.shape[0], bool)
    nf = rig.n_fine
    out[:nf] |= rig.feet & (n[:nf, 1] < -0.4)
    out[:nf] |= rig.head & (n[:nf, 1] > rng.uniform(0.55, 0.8))
    out[:nf] |= model.static
    count = int(rng.integers(1, n_patches + 1)) if n_patches > 0 else 0
    if count:
        xyz = [np.ascontiguousarray(V[:, k], dtype=np.float32) for k in range(3)]
        for c in V[rng.integers(0, V.shape[0], size=count)].astype(np.float32):
            d2 = np.square(xyz[0] - c[0])
            d2 += np.square(xyz[1] - c[1])
            d2 += np.square(xyz[2] - c[2])
            out |= d2 < np.float32(rng.uniform(0.012, 0.045) ** 2)
    return out


def hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    """Convert colours (N, 3) from HSV to RGB, all in [0, 1] (in the input's float type)."""
    one = hsv.dtype.type(1)
    h = hsv[:, 0] - np.floor(hsv[:, 0])
    h *= hsv.dtype.type(6)
    v = np.clip(hsv[:, 2], 0, one)
    vs = v * np.clip(hsv[:, 1], 0, one)
    out = np.empty_like(hsv)
    for c, offset in enumerate((5, 3, 1)):
        k = h + hsv.dtype.type(offset)
        k -= hsv.dtype.type(6) * (k >= 6)
        f = np.minimum(k, 4 - k)
        np.clip(f, 0, one, out=f)
        out[:, c] = v - vs * f
    return out


def shade(albedo_hsv: np.ndarray, normals: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """RGB colours (N, 3) float32 in [0, 1]: albedo lit by fixed studio lights plus illumination noise
    in HSV (per-vertex value and saturation jitter, a small hue jitter, a per-frame gain)."""
    L = (LIGHTS / np.linalg.norm(LIGHTS, axis=1, keepdims=True)).astype(np.float32)
    lit = np.float32(0.38) + np.clip(normals.astype(np.float32) @ L.T, 0, None) @ LIGHT_WEIGHTS.astype(np.float32)
    jitter = rng.standard_normal((3, albedo_hsv.shape[0]), dtype=np.float32)
    lit *= np.float32(rng.uniform(0.93, 1.07))
    hsv = np.empty(albedo_hsv.shape, np.float32)
    hsv[:, 0] = albedo_hsv[:, 0] + np.float32(0.006) * jitter[0]
    hsv[:, 1] = albedo_hsv[:, 1] * (1 + np.float32(0.04) * jitter[1])
    hsv[:, 2] = albedo_hsv[:, 2] * lit * (1 + np.float32(0.035) * jitter[2])
    return hsv_to_rgb(hsv)


@dataclass
class ScanFrame:
    """One simulated scan: vertices (P, 3) m, faces (M, 3), labels (P,), colours (P, 3) in [0, 1] or None."""

    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    colors: np.ndarray | None


def _compact(F: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (K,) of the vertices used by the faces F (M, 3) over n_vertices, and the faces (M, 3)
    renumbered to 0..K-1."""
    used = np.zeros(n_vertices, bool)
    for k in range(3):
        used[F[:, k]] = True
    idx = np.flatnonzero(used)
    remap = np.cumsum(used) - 1
    out = np.empty(F.shape, np.int64, order="F")
    for k in range(3):
        out[:, k] = remap[F[:, k]]
    return idx, out


def _submesh(F: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (K,) of kept vertices that are used by a fully kept face, and those faces (M', 3)
    renumbered to 0..K-1."""
    inside = np.flatnonzero(keep[F[:, 0]] & keep[F[:, 1]] & keep[F[:, 2]])
    return _compact(F[inside], keep.shape[0])


def scan(surface: Surface, rig: Rig, hole: HoleModel, settings: ScannerSettings, rng: np.random.Generator,
         t: float) -> ScanFrame:
    """Scan the clothed surface: visible vertices minus holes, vertex-clustered with a cell size that
    varies over the body (and frame), noisy along the normals, shaded colours (if enabled)."""
    gone = surface.hidden | holes(surface, rig, hole, rng, settings.n_patches)
    idx, F = _submesh(surface.faces, visible(surface, settings.cameras, ~gone))
    V, n, labels = surface.vertices[idx], surface.normals[idx], surface.labels[idx]
    colors = shade(surface.albedo[idx], n, rng) if settings.colour else None
    if settings.cell_m > 0 or settings.patch_cell_m > 0:
        body = idx < rig.n_fine
        coarse = np.zeros(idx.size, bool)
        coarse[body] = (hole.patches.at(hole.patch_basis, t) > 1.0)[idx[body]]
        level = np.where(coarse, 1, 0 if settings.cell_m > 0 else -1)
        size = np.array([settings.cell_m, settings.patch_cell_m]) * rng.uniform(0.92, 1.08)
        clusters = cluster_vertices(V, F, size, level)
        mean = clusters.mean(np.concatenate([V, n] + ([colors] if colors is not None else []), axis=1))
        labels = clusters.majority(labels, 4)
        idx, F = _compact(clusters.faces, clusters.n)
        mean, labels = mean[idx], labels[idx]
        V, n = mean[:, :3], mean[:, 3:6].astype(np.float32)
        n /= np.maximum(np.sqrt(np.einsum("nk,nk->n", n, n)), np.float32(1e-12))[:, None]
        colors = mean[:, 6:] if colors is not None else None
    noise = rng.standard_normal((V.shape[0], 4), dtype=np.float32)
    tangent = noise[:, :3] * np.float32(0.3 * settings.noise_m)
    tangent -= np.einsum("nk,nk->n", tangent, n)[:, None] * n
    tangent += n * (noise[:, 3:] * np.float32(settings.noise_m))
    V = V + tangent
    return ScanFrame(vertices=V, faces=F, labels=labels.astype(np.int64), colors=colors)
