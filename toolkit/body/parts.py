"""Part segmentation of a body model's vertices: one part per joint, and the semantic groups
the segmentation prior and the fitting weights use.

The part of joint j is the region that moves with j (argmax of the skinning weights), as in
SMPL: the part of `left_shoulder` is the upper arm, of `left_wrist` the hand, of `left_ankle`
the foot. The groups, by joint name:

- head: head, neck (the neck is usually uncovered, so it goes with the head)
- hands: wrists and hands; feet: ankles and feet (toes)
- torso: pelvis, spine1-3, collars
- upper_arms: shoulders; forearms: elbows; thighs: hips; calves: knees

A joint with another name (e.g. SMPL-X's jaw, eyes and fingers) joins the group of its
nearest ancestor that has one, so every vertex is in exactly one group.
"""

from __future__ import annotations

import numpy as np

from toolkit.body.model import BodyModel

GROUP_JOINTS = {
    "head": ("head", "neck"),
    "hands": ("left_wrist", "right_wrist", "left_hand", "right_hand"),
    "feet": ("left_ankle", "right_ankle", "left_foot", "right_foot"),
    "torso": ("pelvis", "spine1", "spine2", "spine3", "left_collar", "right_collar"),
    "upper_arms": ("left_shoulder", "right_shoulder"),
    "forearms": ("left_elbow", "right_elbow"),
    "thighs": ("left_hip", "right_hip"),
    "calves": ("left_knee", "right_knee"),
}
GROUPS = tuple(GROUP_JOINTS)


def part_labels(model: BodyModel) -> np.ndarray:
    """Part (joint index) of every vertex, (N,) int in 0..J-1: the argmax of its skinning weights."""
    return np.argmax(model.weights, axis=1)


def joint_groups(model: BodyModel) -> np.ndarray:
    """Group index into GROUPS of every joint, (J,): by name, else that of the nearest named
    ancestor (torso for an unnamed root)."""
    by_name = {joint: g for g, joints in enumerate(GROUP_JOINTS.values()) for joint in joints}
    groups = np.empty(model.n_joints, dtype=np.int64)
    for j, name in enumerate(model.joint_names):
        parent = model.parents[j]
        groups[j] = by_name.get(name, GROUPS.index("torso") if parent < 0 else groups[parent])
    return groups


def semantic_groups(model: BodyModel) -> dict[str, np.ndarray]:
    """Vertex masks {group: (N,) bool} for GROUPS; every vertex is in exactly one."""
    vertex_group = joint_groups(model)[part_labels(model)]
    return {name: vertex_group == g for g, name in enumerate(GROUPS)}
