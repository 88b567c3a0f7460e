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

Garment classes exist only for modes that are (nearly) absent from head and
hands, so the model chosen for a sequence is 'skin only' when every colour
also appears on the bare parts (a naked scan; shading and albedo variation of
skin make several modes, all skin) and 'skin + garments' otherwise.

A garment coloured like skin makes modes that hold both. Whether the torso
wears one is decided by comparing the skin-coloured points (the skin modes'
responsibilities) on the torso with those on head and hands: when the
Mahalanobis distance of their mean colours (in the covariance of the bare
parts) reaches `skin_like_distance`, the torso's skin colour is not the
bare skin's, and a skin mode that fills at least `shared_share` of the
torso's points counts in both the skin and the upper-garment likelihoods
(which creates the upper class when no mode had it). An upper-garment mode
that fills that much of the head-and-hands points counts in both too. Colour
then does not separate the two there and the body prior and the smoothness
decide (the torso is covered by the upper garment in the target outfits;
thighs are not used this way because shorts leave them partly bare). A bare
torso (naked, underwear) matches the head-and-hands skin, so it stays skin
although the prior prefers a shirt there.

Settings come from the data spec's `segmentation` section: fit_points,
max_modes, bic_margin, skin_lift, garment_share, shared_share,
skin_like_distance, point_cost_cap, seed.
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
    {0 skin, 1 upper, 2 lower, 3 further}; member (K, 4) bool, the classes
    whose likelihood each mode counts in (its own class, plus skin or upper
    for a shared mode); bic (k_max,) BIC for k = 1..k_max; mode_shares (K, G)
    share of each mode's points on each group in `group_names`;
    point_cost_cap caps each point's cost per label (nats); skin_distance the
    torso-to-bare skin colour distance the skin-like-garment test measured.
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    mode_class: np.ndarray
    member: np.ndarray | None = None
    bic: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mode_shares: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    group_names: tuple[str, ...] = ()
    point_cost_cap: float = 10.0
    skin_distance: float = 0.0

    def __post_init__(self):
        self.mode_class = np.asarray(self.mode_class, dtype=np.int64)
        if self.member is None:
            self.member = np.eye(len(CLASS_NAMES), dtype=bool)[self.mode_class]
        self.member = np.asarray(self.member, dtype=bool)

    @property
    def n_modes(self) -> int:
        return self.weights.shape[0]

    @property
    def classes(self) -> np.ndarray:
        """Sorted class ids (C,) that some mode counts in."""
        return np.flatnonzero(self.member.any(0))

    @property
    def model_choice(self) -> str:
        """'skin only' when no mode counts in a garment class, else 'skin + garments'."""
        return "skin only" if list(self.classes) == [SKIN] else "skin + garments"

    @property
    def shared(self) -> np.ndarray:
        """(K,) bool: modes counted in more than one class."""
        return self.member.sum(1) > 1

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
        per_class = np.stack([np.logaddexp.reduce(lp[:, self.member[:, c]], axis=1) for c in cls], 1)
        post = per_class - np.logaddexp.reduce(per_class, axis=1, keepdims=True)
        return np.minimum(-post, self.point_cost_cap)

    def predict_class(self, rgb: np.ndarray) -> np.ndarray:
        """Most likely class id (P,) of each colour rgb (P, 3), from colour alone."""
        return self.classes[np.argmin(self.class_costs(rgb), axis=1)]

    def to_dict(self) -> dict:
        """A JSON-ready summary: modes, their class, BIC curve and group shares."""
        return {
            "n_modes": self.n_modes,
            "model": self.model_choice,
            "skin_distance": self.skin_distance,
            "classes": [CLASS_NAMES[c] for c in self.classes],
            "modes": [{"class": CLASS_NAMES[int(c)], "counts_in": [CLASS_NAMES[j] for j in np.flatnonzero(mem)],
                       "weight": float(w), "mean_hsv_feature": mu.tolist(),
                       "group_shares": dict(zip(self.group_names, map(float, sh)))}
                      for c, mem, w, mu, sh in zip(self.mode_class, self.member, self.weights, self.means,
                                                   self.mode_shares if self.mode_shares.size else
                                                   np.zeros((self.n_modes, 0)))],
            "bic": self.bic.tolist(),
            "point_cost_cap": self.point_cost_cap,
        }

    def save(self, path: str | Path) -> None:
        """Write the model to `path` (.npz) and a readable summary beside it (.json), atomically."""
        path = Path(path)
        write_npz(path, weights=self.weights, means=self.means, covariances=self.covariances,
                  mode_class=self.mode_class, member=self.member, bic=self.bic, mode_shares=self.mode_shares,
                  group_names=np.array(self.group_names, dtype=str),
                  point_cost_cap=np.float64(self.point_cost_cap), skin_distance=np.float64(self.skin_distance))
        write_json(path.with_suffix(".json"), self.to_dict())


def load_appearance(path: str | Path) -> Appearance:
    """Read an Appearance written by `Appearance.save`."""
    path = Path(path)
    if not path.is_file():
        raise UnderclothError(f"{path}: no appearance model here; run `undercloth segment` to fit one")
    with np.load(path) as z:
        return Appearance(z["weights"], z["means"], z["covariances"], z["mode_class"], z["member"], z["bic"], z["mode_shares"], tuple(str(g) for g in z["group_names"]),
                          float(z["point_cost_cap"]), float(z["skin_distance"]) if "skin_distance" in z else 0.0)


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


def skin_colour_distance(feats: np.ndarray, skin_resp: np.ndarray, torso: np.ndarray, bare: np.ndarray) -> float:
    """Mahalanobis distance between the mean colour features of skin-coloured points on the torso and on
    head and hands, in the bare points' covariance; feats (P, 3), skin_resp (P,) the skin modes'
    responsibility, torso and bare (P,) bool. 0 when either side has no skin-coloured points."""
    stats = []
    for mask in (torso, bare):
        w = skin_resp * mask
        if w.sum() <= 1e-9:
            return 0.0
        mu = w @ feats / w.sum()
        stats.append((mu, ((w[:, None] * (feats - mu)).T @ (feats - mu)) / w.sum()))
    (mu_t, _), (mu_b, cov_b) = stats
    d = mu_t - mu_b
    return float(np.sqrt(d @ np.linalg.solve(cov_b + 1e-9 * np.eye(3), d)))


def classify_modes(resp: np.ndarray, point_groups: dict[str, np.ndarray], feats: np.ndarray, spec: dict):
    """Class per mode from responsibilities resp (P, K), per-point group masks {name: (P,) bool} and the
    points' colour features (P, 3); spec: the segmentation settings (skin_lift, garment_share,
    shared_share, skin_like_distance).

    Returns (mode_class (K,), member (K, 4) bool, shares (K, G), group names
    (G,), the torso-to-bare skin colour distance); see the module docstring for the rule.
    """
    names = tuple(point_groups)
    G = np.stack([point_groups[n] for n in names], 1).astype(np.float64)
    mass = np.maximum(resp.sum(0), 1e-12)
    shares = (resp.T @ G) / mass[:, None]
    bare = point_groups["head"] | point_groups["hands"]
    torso = point_groups["torso"]
    if not np.any(bare) or not np.any(torso):
        raise UnderclothError("no scan point lies near the template's head and hands (or torso): is the "
                              "registered template aligned with the scan (same units, same frame)?")
    bare_share = (resp.T @ bare) / mass
    skin = bare_share >= float(spec["skin_lift"]) * bare.mean()
    skin[np.argmax(resp[bare].sum(0))] = True
    up = (resp.T @ (torso | point_groups["upper_arms"])) / mass
    lo = (resp.T @ point_groups["thighs"]) / mass
    garment = np.where(up > lo, UPPER, LOWER)
    garment = np.where(np.maximum(up, lo) < float(spec["garment_share"]), FURTHER, garment)
    mode_class = np.where(skin, SKIN, garment).astype(np.int64)
    member = np.eye(len(CLASS_NAMES), dtype=bool)[mode_class]
    shared_share = float(spec["shared_share"])
    fills_torso = resp[torso].sum(0) / torso.sum() >= shared_share
    fills_bare = resp[bare].sum(0) / bare.sum() >= shared_share
    distance = skin_colour_distance(feats, resp[:, skin].sum(1), torso, bare)
    if distance >= float(spec["skin_like_distance"]):
        member[:, UPPER] |= skin & fills_torso
    member[:, SKIN] |= (mode_class == UPPER) & fills_bare
    return mode_class, member, shares, names, distance


def fit_appearance(first_scan, template_vertices: np.ndarray, groups: dict[str, np.ndarray],
                   spec: dict) -> Appearance:
    """Fit the appearance model on one coloured scan registered by template_vertices (N, 3).

    groups: {name: (N,) bool} semantic body groups of the template (keys of
    `toolkit.body.parts.semantic_groups`); spec: the data spec's
    `segmentation` section.
    """
    from toolkit.geometry import PointIndex

    if first_scan.colors is None:
        raise UnderclothError(f"{first_scan.path}: scan has no colours; an appearance model needs a coloured "
                              "scan (use --all-cloth for uncoloured data)")
    rng = np.random.default_rng(spec["seed"])
    valid = np.flatnonzero(np.isfinite(first_scan.points).all(1) & np.isfinite(first_scan.colors).all(1))
    take = rng.choice(valid, size=min(valid.size, int(spec["fit_points"])), replace=False)
    feats = hsv_features(first_scan.colors[take])
    gm, bic = fit_mixture(feats, int(spec["max_modes"]), float(spec["bic_margin"]), int(spec["seed"]))
    _, nearest = PointIndex(template_vertices).nearest(first_scan.points[take])
    point_groups = {k: np.asarray(v, dtype=bool)[nearest] for k, v in groups.items()}
    mode_class, member, shares, names, distance = classify_modes(gm.predict_proba(feats), point_groups, feats, spec)
    app = Appearance(gm.weights_.copy(), gm.means_.copy(), gm.covariances_.copy(), mode_class, member, bic,
                     shares, names, float(spec["point_cost_cap"]), distance)
    log.info("appearance of %s: %d modes (BIC over k=1..%d), classes %s, %s%s", first_scan.path, app.n_modes,
             len(bic), json.dumps([CLASS_NAMES[c] for c in mode_class]), app.model_choice,
             f", {int(app.shared.sum())} shared skin/upper" if app.shared.any() else "")
    return app
