"""Numbers that are not finite (NaN, infinity) are refused wherever a user gives numbers: data specs,
dataset.json; the error names the file and the key."""

import json

import pytest

from toolkit.datasets import Dataset
from toolkit.errors import UnderclothError
from toolkit.specs import load_spec


@pytest.mark.parametrize("text, key", [
    ("weights: {fit: .nan}", "weights.fit"),
    ("weights: {skin: .inf}", "weights.skin"),
    ("solver: {sigma_m: [0.01, -.inf]}", r"solver.sigma_m\[1\]"),
    ("fps: .nan", "fps"),
])
def test_spec_numbers_must_be_finite(tmp_path, text, key):
    path = tmp_path / "ablation.yaml"
    path.write_text(f"extends: buff\n{text}\n")
    with pytest.raises(UnderclothError, match=f"ablation.yaml: key '{key}': .* is not a finite number"):
        load_spec(path)


@pytest.mark.parametrize("meta, key", [
    ('{"fps": NaN}', "fps"),
    ('{"fps": Infinity}', "fps"),
    ('{"units": "mm", "subjects": {"a": {"gender": "female", "height": -Infinity}}}', "subjects.a.height"),
])
def test_dataset_json_numbers_must_be_finite(tmp_path, meta, key):
    (tmp_path / "sequences").mkdir()
    (tmp_path / "dataset.json").write_text(meta)
    assert json.loads(meta)  # Python's json reads NaN and Infinity: the check is the dataset's
    with pytest.raises(UnderclothError, match=f"dataset.json: key '{key}'"):
        Dataset(tmp_path)
