"""`undercloth segment` end to end on a tiny synthetic sequence, the ground-truth bodies standing in for
registration results; and the semantic prior on a shipped model's part segmentation."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from toolkit.body import load_model
from toolkit.body.parts import semantic_groups
from toolkit.cli import main
from toolkit.segment.appearance import LOWER, SKIN, UPPER, load_appearance
from toolkit.segment.prior import semantic_prior
from toolkit.specs import load_spec
from toolkit.synth import SynthConfig, generate

SEQ = "shortshort_hips"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 2-frame soccer-outfit sequence on the test model, with its posed bodies copied as registration."""
    root = tmp_path_factory.mktemp("tiny")
    generate(SynthConfig(out=root / "data", subjects=1, garments=["shortshort"], actions=["hips"], frames=2,
                         resolution=8000, seed=5, models={"female": "test", "male": "test"}), progress=False)
    fits = root / "fits" / "00001" / SEQ
    (fits / "registration").mkdir(parents=True)
    for ply in (root / "data" / "ground_truth" / "00001" / SEQ).glob(f"{SEQ}.*.ply"):
        shutil.copy(ply, fits / "registration" / ply.name)
    return root


def _frames(root: Path) -> list[str]:
    return sorted(p.name.split(".")[1] for p in (root / "data" / "sequences" / "00001" / SEQ).glob("*.ply"))


def test_segment_command_writes_labels_model_and_preview(tiny):
    seq_dir = tiny / "data" / "sequences" / "00001" / SEQ
    assert main(["segment", str(seq_dir), "--fits", str(tiny / "fits"), "--model", "test"]) == 0
    labels_dir = tiny / "fits" / "00001" / SEQ / "labels"
    for frame in _frames(tiny):
        labels = np.load(labels_dir / f"labels.{frame}.npy")
        truth = np.load(tiny / "data" / "ground_truth" / "00001" / SEQ / f"labels.{frame}.npy")
        assert labels.shape == truth.shape
        assert np.mean(labels == truth) > 0.9
        assert np.load(labels_dir / f"vertex_labels.{frame}.npy").shape == (load_model("test").n_vertices,)
    assert (labels_dir / f"labels.{_frames(tiny)[0]}.png").stat().st_size > 1000
    app = load_appearance(labels_dir / "appearance.npz")
    assert SKIN in app.classes and UPPER in app.classes
    summary = json.loads((labels_dir / "segment.json").read_text())
    assert sorted(summary["frames"]) == _frames(tiny) and summary["prior"]


def test_segment_all_cloth_and_missing_registration(tiny, tmp_path, capsys):
    seq_dir = tiny / "data" / "sequences" / "00001" / SEQ
    out = tmp_path / "all_cloth"
    assert main(["segment", str(seq_dir), "--fits", str(tiny / "fits"), "--model", "test", "--all-cloth",
                 "--out", str(out)]) == 0
    labels = np.load(out / "labels" / f"labels.{_frames(tiny)[0]}.npy")
    assert np.all(labels == UPPER)
    assert not (out / "labels" / "appearance.npz").exists()
    assert main(["segment", str(seq_dir), "--fits", str(tmp_path / "nothing"), "--model", "test"]) == 2
    assert "registration" in capsys.readouterr().err


def test_semantic_prior_on_model_parts():
    model = load_model("test")
    groups = semantic_groups(model)
    spec = load_spec("buff")["segmentation"]
    cost = semantic_prior(model, spec)
    assert cost.shape == (model.n_vertices, 4)
    assert np.all(cost[groups["hands"] | groups["head"]].argmin(1) == SKIN)
    assert np.all(cost[groups["thighs"]].argmin(1) == LOWER)
    assert np.all(cost[groups["calves"] | groups["feet"], UPPER] >= spec["forbid"])
    assert np.all(cost[groups["upper_arms"] | groups["forearms"], LOWER] >= spec["forbid"])
    waist_torso = groups["torso"] & (cost[:, LOWER] < spec["forbid"])
    assert 0 < waist_torso.sum() < groups["torso"].sum()
