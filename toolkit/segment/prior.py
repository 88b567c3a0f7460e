"""Semantic body prior: per-vertex label costs eps_i(s) from the body model's part segmentation.

Two kinds of terms (BUFF supplementary, section 2):
- prefer (cost `prefer` for any other label): head and hands skin, torso
  upper garment, thighs lower garment;
- forbid (cost `forbid`, large but finite): the upper body (everything above
  the waist: torso without pelvis and spine1, arms, hands, head) may not be
  lower garment; calves and feet may not be upper garment.
Where a vertex is in both a prefer and a forbid set the costs add.
"""

from __future__ import annotations

import numpy as np

from toolkit.body.parts import part_labels, semantic_groups
from toolkit.segment.appearance import LOWER, SKIN, UPPER

N_CLASSES = 4
WAIST_JOINTS = ("pelvis", "spine1", "left_hip", "right_hip")


def prior_from_groups(groups: dict[str, np.ndarray], waist: np.ndarray, prefer: float,
                      forbid: float) -> np.ndarray:
    """Prior costs (N, 4) from semantic group masks {name: (N,) bool} and a waist mask (N,) bool.

    `waist` marks vertices that trousers may cover although they are in
    `torso` (pelvis, lower spine); they are exempt from the upper-body ban.
    """
    n = next(iter(groups.values())).shape[0]
    cost = np.zeros((n, N_CLASSES))
    labels = np.arange(N_CLASSES)
    for names, label in ((("head", "hands"), SKIN), (("torso",), UPPER), (("thighs",), LOWER)):
        mask = np.logical_or.reduce([groups[k] for k in names])
        cost[mask] += prefer * (labels != label)
    upper_body = np.logical_or.reduce([groups[k] for k in ("torso", "upper_arms", "forearms", "hands", "head")])
    cost[upper_body & ~waist, LOWER] += forbid
    cost[groups["calves"] | groups["feet"], UPPER] += forbid
    return cost


def semantic_prior(model, spec: dict) -> np.ndarray:
    """Prior costs (N, 4) over labels (skin, upper, lower, further) for the vertices of a BodyModel.

    spec: the data spec's `segmentation` section (keys `prefer`, `forbid`).
    """
    parts = part_labels(model)
    waist_ids = [model.joint_names.index(j) for j in WAIST_JOINTS if j in model.joint_names]
    waist = np.isin(parts, waist_ids)
    return prior_from_groups(semantic_groups(model), waist, float(spec["prefer"]), float(spec["forbid"]))
