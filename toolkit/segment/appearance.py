"""Appearance model: one Gaussian mixture over scan colours, its modes grouped into skin and garment classes.

Colours are encoded hue-safe: HSV as (s cos h, s sin h, v), so hue wraps
around and a grey (s = 0) has no hue to misplace. The mixture is fitted on
one frame (the first of a sequence); its number of modes is the smallest k
whose BIC is within `bic_margin` (a fraction of the BIC drop from k = 1 to the
best k) of the best, so a mixture that over-splits for a tiny BIC gain is not
chosen.

Modes become classes by where their points fall on the registered template:
each scan point is assigned to its nearest template vertex, whose semantic
body group is known. Skin = the mode holding most head-and-hands points, plus
any mode whose share of points on head and hands is at least `skin_lift`
times the share of all points there (head and hands are bare in the target
captures). Every other mode is a garment: upper (1) if more of its points are
on torso and upper arms than on thighs, lower (2) otherwise, and a further
garment (3, socks, shoes, a second layer) when neither share reaches
`garment_share`.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.errors import UnderclothError
from toolkit.io_atomic import write_json, write_npz

log = logging.getLogger(__name__)

SKIN, UPPER, LOWER, FURTHER = 0, 1, 2, 3
CLASS_NAMES = ("skin", "upper", "lower", "further")

DEFAULTS = {
    "fit_points": 20000,
    "max_modes": 8,
    "bic_margin": 0.02,
    "skin_lift": 1.0,
    "garment_share": 0.2,
    "point_cost_cap": 10.0,
    "seed": 0,
}


def hsv_features(rgb: np.ndarray) -> np.ndarray:
    """Hue-safe HSV features (P, 3) = (s cos h, s sin h, v) of colours rgb (P, 3) in [0, 1]."""
    rgb = np.clip(np.asarray(rgb, dtype=np.float64).reshape(-1, 3), 0.0, 1.0)
    r, g, b = rgb.T
    v = rgb.max(1)
    c = v - rgb.min(1)
    s = np.where(v > 0, c / np.where(v > 0, v, 1.0), 0.0)
    cs = np.where(c > 0, c, 1.0)
    h = np.select([c == 0, v == r, v == g], [0.0, ((g - b) / cs) % 6.0, (b - r) / cs + 2.0],
                  (r - g) / cs + 4.0) * (np.pi / 3.0)
    return np.stack([s * np.cos(h), s * np.sin(h), v], 1)


@dataclass
class Appearance:
    """A fitted Gaussian mixture in hsv_features space with a class per mode.

    weights (K,), means (K, 3), covariances (K, 3, 3), mode_class (K,) int in
    {0 skin, 1 upper, 2 lower, 3 further}; bic (k_max,) BIC for k = 1..k_max;
    mode_shares (K, G) share of each mode's points on each group in
    `group_names`; point_cost_cap caps each point's cost per label (nats).
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    mode_class: np.ndarray
    bic: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mode_shares: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    group_names: tuple[str, ...] = ()
    point_cost_cap: float = DEFAULTS["point_cost_cap"]

    @property
    def n_modes(self) -> int:
        return self.weights.shape[0]

    @property
    def classes(self) -> np.ndarray:
        """Sorted class ids (C,) that some mode belongs to."""
        return np.unique(self.mode_class)

    def mode_log_prob(self, feats: np.ndarray) -> np.ndarray:
        """log(pi_m N(f | mu_m, Sigma_m)) (P, K) for features feats (P, 3)."""
        out = np.empty((feats.shape[0], self.n_modes))
        for m in range(self.n_modes):
            L = np.linalg.cholesky(self.covariances[m])
            z = np.linalg.solve(L, (feats - self.means[m]).T)
            out[:, m] = (np.log(self.weights[m]) - 0.5 * np.einsum("ij,ij->j", z, z)
                         - np.log(np.diag(L)).sum() - 1.5 * np.log(2 * np.pi))
        return out

    def class_costs(self, rgb: np.ndarray) -> np.ndarray:
        """Per-point label costs (P, C) = -log P(class | colour), capped, for colours rgb (P, 3) in [0, 1].

        Columns follow `classes`; a class's likelihood is the sum of its
        modes' weighted densities. Costs differ from -log p_j(class) by a
        per-point constant, which leaves the MRF's minimiser unchanged.
        """
        lp = self.mode_log_prob(hsv_features(rgb))
        cls = self.classes
        per_class = np.stack([np.logaddexp.reduce(lp[:, self.mode_class == c], axis=1) for c in cls], 1)
        post = per_class - np.logaddexp.reduce(per_class, axis=1, keepdims=True)
        return np.minimum(-post, self.point_cost_cap)

    def predict_class(self, rgb: np.ndarray) -> np.ndarray:
        """Most likely class id (P,) of each colour rgb (P, 3), from colour alone."""
        return self.classes[np.argmin(self.class_costs(rgb), axis=1)]

    def to_dict(self) -> dict:
        """A JSON-ready summary: modes, their class, BIC curve and group shares."""
        return {
            "n_modes": self.n_modes,
            "classes": [CLASS_NAMES[c] for c in self.classes],
            "modes": [{"class": CLASS_NAMES[int(c)], "weight": float(w), "mean_hsv_feature": mu.tolist(),
                       "group_shares": dict(zip(self.group_names, map(float, sh)))}
                      for c, w, mu, sh in zip(self.mode_class, self.weights, self.means,
                                              self.mode_shares if self.mode_shares.size else
                                              np.zeros((self.n_modes, 0)))],
            "bic": self.bic.tolist(),
            "point_cost_cap": self.point_cost_cap,
        }

    def save(self, path: str | Path) -> None:
        """Write the model to `path` (.npz) and a readable summary beside it (.json), atomically."""
        path = Path(path)
        write_npz(path, weights=self.weights, means=self.means, covariances=self.covariances,
                  mode_class=self.mode_class, bic=self.bic, mode_shares=self.mode_shares,
                  group_names=np.array(self.group_names, dtype=str),
                  point_cost_cap=np.float64(self.point_cost_cap))
        write_json(path.with_suffix(".json"), self.to_dict())


def load_appearance(path: str | Path) -> Appearance:
    """Read an Appearance written by `Appearance.save`."""
    path = Path(path)
    if not path.is_file():
        raise UnderclothError(f"{path}: no appearance model here; run `undercloth segment` to fit one")
    with np.load(path) as z:
        return Appearance(z["weights"], z["means"], z["covariances"], z["mode_class"].astype(np.int64),
                          z["bic"], z["mode_shares"], tuple(str(g) for g in z["group_names"]),
                          float(z["point_cost_cap"]))


def choose_k(bic: np.ndarray, margin: float) -> int:
    """Smallest k (1-based) with BIC within margin * (BIC(1) - min BIC) of the minimum."""
    bic = np.asarray(bic, dtype=np.float64)
    best = bic.min()
    span = max(bic[0] - best, 0.0)
    return int(np.flatnonzero(bic <= best + margin * span)[0]) + 1


def fit_mixture(feats: np.ndarray, max_modes: int, margin: float, seed: int):
    """Fit mixtures with k = 1..max_modes to feats (P, 3); return the one chosen by `choose_k` and the BIC curve."""
    from sklearn.mixture import GaussianMixture

    fits, bic = [], []
    for k in range(1, max_modes + 1):
        gm = GaussianMixture(k, covariance_type="full", reg_covar=1e-5, n_init=1, random_state=seed,
                             init_params="k-means++", max_iter=200).fit(feats)
        fits.append(gm)
        bic.append(gm.bic(feats))
    bic = np.array(bic)
    return fits[choose_k(bic, margin) - 1], bic


def classify_modes(resp: np.ndarray, point_groups: dict[str, np.ndarray], skin_lift: float,
                   garment_share: float) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Class per mode (K,) from responsibilities resp (P, K) and per-point group masks {name: (P,) bool}.

    Returns (mode_class (K,), shares (K, G), group names (G,)); see the module
    docstring for the rule.
    """
    names = tuple(point_groups)
    G = np.stack([point_groups[n] for n in names], 1).astype(np.float64)
    mass = resp.sum(0)
    shares = (resp.T @ G) / np.maximum(mass, 1e-12)[:, None]
    bare = point_groups["head"] | point_groups["hands"]
    if not np.any(bare):
        raise UnderclothError("no scan point lies near the template's head or hands: is the registered "
                              "template aligned with the scan (same units, same frame)?")
    bare_share = (resp.T @ bare) / np.maximum(mass, 1e-12)
    skin = bare_share >= skin_lift * bare.mean()
    skin[np.argmax(resp[bare].sum(0))] = True
    upper = point_groups["torso"] | point_groups["upper_arms"]
    up = (resp.T @ upper) / np.maximum(mass, 1e-12)
    lo = (resp.T @ point_groups["thighs"]) / np.maximum(mass, 1e-12)
    garment = np.where(up > lo, UPPER, LOWER)
    garment = np.where(np.maximum(up, lo) < garment_share, FURTHER, garment)
    return np.where(skin, SKIN, garment).astype(np.int64), shares, names


def fit_appearance(first_scan, template_vertices: np.ndarray, groups: dict[str, np.ndarray],
                   spec: dict | None = None) -> Appearance:
    """Fit the appearance model on one coloured scan registered by template_vertices (N, 3).

    groups: {name: (N,) bool} semantic body groups of the template (keys of
    `toolkit.body.parts.semantic_groups`); spec: the data spec's
    `segmentation` section (missing keys take DEFAULTS).
    """
    from toolkit.geometry import PointIndex

    cfg = {**DEFAULTS, **(spec or {})}
    if first_scan.colors is None:
        raise UnderclothError(f"{first_scan.path}: scan has no colours; an appearance model needs a coloured "
                              "scan (use --all-cloth for uncoloured data)")
    rng = np.random.default_rng(cfg["seed"])
    P = first_scan.points.shape[0]
    take = rng.choice(P, size=min(P, int(cfg["fit_points"])), replace=False)
    feats = hsv_features(first_scan.colors[take])
    gm, bic = fit_mixture(feats, int(cfg["max_modes"]), float(cfg["bic_margin"]), int(cfg["seed"]))
    _, nearest = PointIndex(template_vertices).nearest(first_scan.points[take])
    nearest = np.asarray(nearest).reshape(-1)
    point_groups = {k: np.asarray(v, dtype=bool)[nearest] for k, v in groups.items()}
    mode_class, shares, names = classify_modes(gm.predict_proba(feats), point_groups,
                                               float(cfg["skin_lift"]), float(cfg["garment_share"]))
    app = Appearance(gm.weights_.copy(), gm.means_.copy(), gm.covariances_.copy(), mode_class, bic, shares,
                     names, float(cfg["point_cost_cap"]))
    log.info("appearance: %d modes (BIC over k=1..%d), classes %s", app.n_modes, len(bic),
             json.dumps([CLASS_NAMES[c] for c in mode_class]))
    return app
