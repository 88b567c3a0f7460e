"""The SMPL-format body model: arrays, validation, loading and saving the project's npz."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from toolkit.body.formats import read_model_file
from toolkit.errors import UnderclothError, closest
from toolkit.io_atomic import atomic_path

SMPL_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand",
)
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

MODELS_DIR = Path(__file__).resolve().parent / "models"
SHIPPED = ("female", "male", "neutral", "test")


@dataclass
class BodyModel:
    """An SMPL-format linear blend skinning model (float64 arrays, metres).

    v_template (N, 3), f (F, 3) int, shapedirs (N, 3, B), J_regressor (J, N)
    dense or scipy.sparse, weights (N, J), parents (J,) with -1 for the root,
    posedirs (N, 3, 9 (J - 1)) or None (no pose correctives).
    """

    v_template: np.ndarray
    f: np.ndarray
    shapedirs: np.ndarray
    J_regressor: np.ndarray | sp.spmatrix
    weights: np.ndarray
    parents: np.ndarray
    posedirs: np.ndarray | None = None
    gender: str = "neutral"
    joint_names: tuple[str, ...] = SMPL_JOINT_NAMES
    source: str = ""
    licence: str = ""
    path: str = ""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        self.v_template = np.asarray(self.v_template, dtype=np.float64)
        self.f = np.asarray(self.f, dtype=np.int64)
        self.shapedirs = np.asarray(self.shapedirs, dtype=np.float64)
        if sp.issparse(self.J_regressor):
            self.J_regressor = sp.csr_matrix(self.J_regressor, dtype=np.float64)
        else:
            self.J_regressor = np.asarray(self.J_regressor, dtype=np.float64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        self.parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        if self.posedirs is not None:
            self.posedirs = np.asarray(self.posedirs, dtype=np.float64)
        self.joint_names = tuple(str(n) for n in self.joint_names)
        self._validate()

    @property
    def n_vertices(self) -> int:
        return self.v_template.shape[0]

    @property
    def n_joints(self) -> int:
        return self.parents.shape[0]

    @property
    def n_betas(self) -> int:
        return self.shapedirs.shape[2]

    def _fail(self, problem: str):
        where = self.path or "body model"
        raise UnderclothError(f"{where}: {problem}")

    def _validate(self):
        n = self.v_template.shape[0] if self.v_template.ndim == 2 else -1
        if self.v_template.ndim != 2 or self.v_template.shape[1] != 3 or n < 4:
            self._fail(f"v_template must be (N, 3), got {self.v_template.shape}")
        if self.f.ndim != 2 or self.f.shape[1] != 3 or self.f.size == 0:
            self._fail(f"f must be (F, 3), got {self.f.shape}")
        if self.f.min() < 0 or self.f.max() >= n:
            self._fail(f"f indexes vertices outside 0..{n - 1}")
        if self.shapedirs.ndim != 3 or self.shapedirs.shape[:2] != (n, 3):
            self._fail(f"shapedirs must be ({n}, 3, B), got {self.shapedirs.shape}")
        nj = self.parents.shape[0]
        if self.J_regressor.shape != (nj, n):
            self._fail(f"J_regressor must be ({nj}, {n}), got {self.J_regressor.shape}")
        if self.weights.shape != (n, nj):
            self._fail(f"weights must be ({n}, {nj}), got {self.weights.shape}")
        if self.parents[0] != -1 or np.any(self.parents[1:] >= np.arange(1, nj)) or np.any(self.parents[1:] < 0):
            self._fail("kinematic tree must list each joint after its parent, root first (-1)")
        if self.posedirs is not None and self.posedirs.shape != (n, 3, 9 * (nj - 1)):
            self._fail(f"posedirs must be ({n}, 3, {9 * (nj - 1)}), got {self.posedirs.shape}")
        if len(self.joint_names) != nj:
            self._fail(f"{len(self.joint_names)} joint names for {nj} joints")
        jr = self.J_regressor.data if sp.issparse(self.J_regressor) else self.J_regressor
        for name, arr in (("v_template", self.v_template), ("shapedirs", self.shapedirs),
                          ("J_regressor", jr), ("weights", self.weights), ("posedirs", self.posedirs)):
            if arr is not None and not np.all(np.isfinite(arr)):
                self._fail(f"{name} contains NaN or inf values")

    def J_regress(self, vertices: np.ndarray) -> np.ndarray:
        """Joint positions (J, 3) regressed from vertices (N, 3)."""
        return np.asarray(self.J_regressor @ vertices)

    def rest_shape(self, beta: np.ndarray | None = None) -> np.ndarray:
        """T(beta) = v_template + shapedirs . beta, (N, 3); beta (B,) or shorter."""
        if beta is None:
            return self.v_template.copy()
        beta = np.asarray(beta, dtype=np.float64).reshape(-1)
        b = min(beta.shape[0], self.n_betas)
        return self.v_template + self.shapedirs[:, :, :b] @ beta[:b]

    def rest_joints(self, beta: np.ndarray | None = None) -> np.ndarray:
        """J(beta) = J_regressor . T(beta), (J, 3)."""
        return self.J_regress(self.rest_shape(beta))

    def save(self, path: str | Path) -> None:
        """Write the project's compressed float32 npz format (atomically)."""
        jr = self.J_regressor.toarray() if sp.issparse(self.J_regressor) else self.J_regressor
        arrays = dict(
            v_template=self.v_template.astype(np.float32), f=self.f.astype(np.int32),
            shapedirs=self.shapedirs.astype(np.float32), J_regressor=jr.astype(np.float32),
            weights=self.weights.astype(np.float32), parents=self.parents.astype(np.int32),
            gender=np.array(self.gender), joint_names=np.array(self.joint_names),
            source=np.array(self.source), licence=np.array(self.licence),
            format=np.array("undercloth-body-1"),
        )
        if self.posedirs is not None:
            arrays["posedirs"] = self.posedirs.astype(np.float32)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)


def resolve_model_path(name_or_path: str | Path) -> Path:
    """A shipped model name (female, male, neutral, test) or a file path -> existing path."""
    s = str(name_or_path)
    if s in SHIPPED:
        p = MODELS_DIR / f"{s}.npz"
        if not p.exists():
            raise UnderclothError(f"{p}: shipped model missing; reinstall undercloth or regenerate "
                                  "it with `python -m toolkit.body.export_anny`")
        return p
    p = Path(s).expanduser()
    if not p.exists():
        close = closest(s.lower(), SHIPPED)
        hint = f"did you mean {close}? " if close and "/" not in s else ""
        raise UnderclothError(f"{p}: model file not found; {hint}give a path to an SMPL .pkl/.npz or one of "
                              f"{', '.join(SHIPPED)}")
    return p


def load_model(name_or_path: str | Path = "neutral") -> BodyModel:
    """Load a shipped model by name, or an SMPL .pkl, smplx-style .npz or project .npz file."""
    path = resolve_model_path(name_or_path)
    fields = read_model_file(path)
    n_joints = len(fields["parents"])
    fields.setdefault("joint_names", (SMPL_JOINT_NAMES + tuple(
        f"joint{j}" for j in range(len(SMPL_JOINT_NAMES), n_joints)))[:n_joints])
    try:
        return BodyModel(**fields, path=str(path))
    except (TypeError, ValueError) as exc:  # arrays of a kind numpy cannot convert
        raise UnderclothError(f"{path}: cannot read model file ({type(exc).__name__}: {exc})") from exc


def model_summary(model: BodyModel) -> dict[str, str]:
    """What `undercloth model info` prints: sizes, pose correctives, gender, source, licence."""
    return {
        "file": model.path,
        "vertices": str(model.n_vertices),
        "faces": str(model.f.shape[0]),
        "joints": f"{model.n_joints} ({', '.join(model.joint_names)})",
        "shape coefficients": str(model.n_betas),
        "pose correctives": "yes" if model.posedirs is not None else "no",
        "gender": model.gender,
        "source": model.source or "unknown",
        "licence": model.licence or "unknown (see the file's own terms)",
    }
