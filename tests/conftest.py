"""Shared test fixtures: small meshes and models, and result layouts written for the evaluation tests.

Each fixture returns a factory (a function or a small object), so a test chooses the size and
parameters it needs: `def test_x(ellipsoid): V, F = ellipsoid(10, 14)`.
"""

import json
from dataclasses import dataclass

import numpy as np
import pytest

from toolkit.body.lbs import pose_body
from toolkit.body.model import SMPL_PARENTS, BodyModel
from toolkit.geometry import vertex_normals
from toolkit.results import frame_name
from toolkit.scan import write_ply
from toolkit.synth.generate import SynthConfig, generate


def _ellipsoid(n_lat=30, n_lon=40, radii=(0.2, 0.85, 0.15)):
    """A closed ellipsoid mesh (person-sized, metres) with outward winding: V (N, 3), F (M, 3)."""
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.sin(la) * np.cos(lo), np.cos(la), np.sin(la) * np.sin(lo)], -1).reshape(-1, 3)
    V = np.vstack([[0, 1, 0], ring, [0, -1, 0]]) * radii
    idx = 1 + np.arange((n_lat - 1) * n_lon).reshape(n_lat - 1, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    top = np.column_stack([np.zeros(n_lon, int), nxt[0], idx[0]])
    quads_a = np.stack([idx[:-1], nxt[:-1], nxt[1:]], -1).reshape(-1, 3)
    quads_b = np.stack([idx[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 3)
    bottom = np.column_stack([np.full(n_lon, len(V) - 1), idx[-1], nxt[-1]])
    F = np.vstack([top, quads_a, quads_b, bottom])
    return V, F


def _sphere(radius=0.1, resolution=30):
    """An icosphere-like triangle mesh (N, 3), (M, 3) in metres."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=resolution)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64)


def _toy_model(n_around=24, n_along=41):
    """A two-joint tube model (Y up, 1 m long, bends at y = 0), without shape or pose correctives."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius=0.08, height=1.0, resolution=n_around, split=n_along - 1)
    V = np.asarray(m.vertices, dtype=np.float64)[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    F = np.asarray(m.triangles, dtype=np.int64)[:, [0, 2, 1]]
    w1 = 1.0 / (1.0 + np.exp(-V[:, 1] / 0.05))
    J = np.zeros((2, len(V)))
    bottom, mid = np.isclose(V[:, 1], -0.5), np.abs(V[:, 1]) < 1e-6
    J[0, bottom] = 1.0 / bottom.sum()
    J[1, mid] = 1.0 / mid.sum()
    return BodyModel(v_template=V, f=F, shapedirs=np.zeros((len(V), 3, 1)), J_regressor=J,
                     weights=np.column_stack([1 - w1, w1]), parents=np.array([-1, 0]), joint_names=("root", "mid"))


def _random_model(n=60, n_betas=4, posedirs=True, seed=0) -> BodyModel:
    """A small random SMPL-format model (24 joints) for derivative tests."""
    rng = np.random.default_rng(seed)
    V = rng.normal(size=(n, 3)) * 0.3
    f = np.stack([np.arange(n), (np.arange(n) + 1) % n, (np.arange(n) + 2) % n], 1)
    w = rng.random((n, 24)) ** 4
    w /= w.sum(1, keepdims=True)
    Jr = rng.random((24, n))
    Jr /= Jr.sum(1, keepdims=True)
    pd = rng.normal(size=(n, 3, 207)) * 0.01 if posedirs else None
    return BodyModel(v_template=V, f=f, shapedirs=rng.normal(size=(n, 3, n_betas)) * 0.05, J_regressor=Jr,
                     weights=w, parents=np.array(SMPL_PARENTS), posedirs=pd)


PARTS = [  # centre, radii: a standing person made of ellipsoids, arms 3.5 cm from the torso
    ((0.0, 1.2, 0.0), (0.17, 0.3, 0.11)),
    ((0.0, 1.62, 0.0), (0.09, 0.11, 0.1)),
    ((-0.1, 0.47, 0.0), (0.07, 0.45, 0.07)),
    ((0.1, 0.47, 0.0), (0.07, 0.45, 0.07)),
    ((-0.255, 1.15, 0.0), (0.045, 0.3, 0.045)),
    ((0.255, 1.15, 0.0), (0.045, 0.3, 0.045)),
]


def _person_cloud(n=40000, seed=0):
    """Points (P, 3) on the outer surface of the ellipsoid person, with analytic outward normals (P, 3)."""
    rng = np.random.default_rng(seed)
    pts, nrm = [], []
    for c, r in PARTS:
        u = rng.normal(size=(n // len(PARTS), 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        pts.append(np.asarray(c) + u * r)
        g = u / np.asarray(r)
        nrm.append(g / np.linalg.norm(g, axis=1, keepdims=True))
    P, N = np.vstack(pts), np.vstack(nrm)
    inside_other = np.zeros(len(P), bool)
    for c, r in PARTS:
        inside_other |= (((P - c) / r) ** 2).sum(1) < 0.98
    return P[~inside_other], N[~inside_other]


@pytest.fixture(scope="session")
def person_cloud():
    return _person_cloud


@pytest.fixture(scope="session")
def ellipsoid():
    return _ellipsoid


@pytest.fixture(scope="session")
def sphere():
    return _sphere


@pytest.fixture(scope="session")
def toy_model():
    return _toy_model


@pytest.fixture(scope="session")
def random_model():
    return _random_model


@dataclass(frozen=True)
class BuffLayout:
    """A BUFF-like dataset of ground-truth spheres and results whose methods are the spheres pushed out
    along their normals: `write(tmp_path, {method: offset_mm}, units)` -> (dataset root, results folder)."""

    subjects: tuple = ("00096", "00005")
    seqs: tuple = ("shortlong_hips", "shortshort_hips", "shortlong_tilt_twist_left")
    frames: tuple = (3, 4, 5)

    @staticmethod
    def frame_offset(frame):
        """Where the sphere 'body' is in a frame (metres)."""
        return np.array([0.01 * frame, 1.0, -0.02 * frame])

    def write(self, tmp_path, offsets_mm=None, units="mm"):
        """GT spheres per frame; methods = GT pushed out along normals by offsets_mm[method]."""
        offsets_mm = offsets_mm or {"detailed": 2.0, "naive": 5.0}
        scale = 1000.0 if units == "mm" else 1.0
        V, F = _sphere(0.1, 30)
        N = vertex_normals(V, F)
        root, out = tmp_path / "data", tmp_path / "out"
        root.mkdir(parents=True)
        (root / "dataset.json").write_text(json.dumps({"kind": "buff", "units": units, "fps": 60,
                                                       "subjects": {s: {"gender": "female"} for s in self.subjects}}))
        for s in self.subjects:
            for q in self.seqs:
                for f in self.frames:
                    gt = V + self.frame_offset(f)
                    write_ply(root / "ground_truth" / s / q / frame_name(q, f), gt * scale, F)
                    write_ply(root / "sequences" / s / q / frame_name(q, f), gt * scale, F)
                    for m, off in offsets_mm.items():
                        write_ply(out / s / q / m / frame_name(q, f), (gt + off * 1e-3 * N) * scale, F)
                    write_ply(out / s / q / "registration" / frame_name(q, f), gt * scale, F)
        return root, out


@pytest.fixture(scope="session")
def buff_layout():
    return BuffLayout()


def _perturbed_copies(root, out, offsets_mm):
    """Write each ground-truth body of the dataset at root pushed out along its normals by offsets_mm[method] as
    that method's result under out."""
    from toolkit.datasets import Dataset
    from toolkit.scan import read_mesh

    for seq in Dataset(root).sequences():
        for f in seq.frames:
            path = seq.gt_body_path(f)
            V, F = read_mesh(path)
            for method, off in offsets_mm.items():
                write_ply(out / seq.subject / seq.name / method / path.name, V + off * vertex_normals(V, F), F)


@pytest.fixture(scope="session")
def perturbed_copies():
    """f(root, out, {method: offset in the dataset's units}): ground truth pushed out along its normals as methods."""
    return _perturbed_copies


MARKER_VERTS = np.array([5, 100, 333, 600, 777])


def _posed_sequence(model, n_frames):
    """Bodies (K, N, 3) bending over time and markers (K, L, 3) 10 mm out along the normals of MARKER_VERTS."""
    bodies, markers = [], []
    for k in range(n_frames):
        V = pose_body(model, np.array([[0, 0.05 * k, 0], [0.04 * k, 0, 0]]), np.array([0.0, 0.9, 0.01 * k])).vertices
        bodies.append(V)
        markers.append(V[MARKER_VERTS] + 0.01 * vertex_normals(V, model.f)[MARKER_VERTS])
    return np.array(bodies), np.array(markers)


def _write_inria(tmp_path, n_frames=12):
    """An INRIA-like layout in mm: scans, markers.npz, a `detailed` method equal to the truth and a shifted `naive`:
    (dataset root, results folder, the toy model)."""
    model = _toy_model()
    bodies, markers = _posed_sequence(model, n_frames)
    root, out, seq = tmp_path / "data", tmp_path / "out", "layered_knee"
    (root / "ground_truth" / "s1" / seq).mkdir(parents=True)
    (root / "dataset.json").write_text(json.dumps({"kind": "inria", "units": "mm", "fps": 30, "subjects": {"s1": {}}}))
    np.savez(root / "ground_truth" / "s1" / seq / "markers.npz", positions=markers * 1000,
             names=np.array([f"m{i}" for i in range(len(MARKER_VERTS))]))
    for k in range(n_frames):
        write_ply(root / "sequences" / "s1" / seq / frame_name(seq, 10 + k), bodies[k] * 1000, model.f)
        write_ply(out / "s1" / seq / "detailed" / frame_name(seq, 10 + k), bodies[k] * 1000, model.f)
        write_ply(out / "s1" / seq / "naive" / frame_name(seq, 10 + k), (bodies[k] + [0, 0, 0.005]) * 1000, model.f)
    return root, out, model


@pytest.fixture(scope="session")
def posed_sequence():
    """The toy model bending over time with markers 10 mm off its surface: f(model, n_frames) -> (bodies, markers)."""
    return _posed_sequence


@pytest.fixture(scope="session")
def write_inria():
    return _write_inria


@pytest.fixture(scope="session")
def person_mesh_mm():
    """An ellipsoid person standing on y = 0, in mm: f(n_lat, n_lon) -> V (N, 3), F (M, 3)."""
    def make(n_lat, n_lon):
        V, F = _ellipsoid(n_lat, n_lon, radii=(0.2, 0.85, 0.15))
        return (V + [0, 0.9, 0]) * 1000.0, F
    return make


@pytest.fixture(scope="session")
def small_buff(tmp_path_factory):
    """A factory of small synthetic BUFF-like datasets (subject 00001, shortlong_hips, shaped by the test
    model): small_buff(frames, resolution=3000) -> the dataset root, made once per session per size.
    Tests read these datasets and never change them."""
    made = {}

    def make(frames: int, resolution: int = 3000):
        if (frames, resolution) not in made:
            root = tmp_path_factory.mktemp("small_buff")
            generate(SynthConfig(out=root, kind="buff", subjects=1, garments=["shortlong"], actions=["hips"],
                                 frames=frames, resolution=resolution, seed=1,
                                 models={"female": "test", "male": "test"}), progress=False)
            made[frames, resolution] = root
        return made[frames, resolution]
    return make
