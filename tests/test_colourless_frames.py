"""A scan without colours in a coloured (BUFF) dataset: labelled all cloth and recorded per frame in run.json
(`downgrades`), the colour model fitted on a frame that has colours; `fit --strict` refuses it."""

import json
import shutil

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.errors import UnderclothError
from toolkit.pipeline import FitOptions, fit_path
from toolkit.scan import read_mesh, read_scan, write_ply
from toolkit.segment.frame import CLOTH

pytestmark = pytest.mark.slow

SEQ = "shortlong_hips"
OPTIONS = dict(model="test", frames="0:2")


@pytest.fixture(scope="module")
def dataset(small_buff, tmp_path_factory):
    """Two coloured BUFF-like frames, the first written again without its colours."""
    root = tmp_path_factory.mktemp("data") / "buff"
    shutil.copytree(small_buff(2), root)
    first = root / "sequences" / "00001" / SEQ / f"{SEQ}.000001.ply"
    write_ply(first, *read_mesh(first))
    assert read_scan(first).colors is None
    return root, first


@pytest.fixture(scope="module")
def fitted(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("fitted")
    return out, fit_path(dataset[0], out, FitOptions(**OPTIONS))[0]


def test_colourless_frame_is_all_cloth_and_recorded(dataset, fitted):
    (root, first), (out, run) = dataset, fitted
    seq_dir = out / "00001" / SEQ
    assert run["downgrades"] == {"000001": {"file": str(first), "problem": "no vertex colours",
                                            "done": "every point labelled cloth"}}
    assert any(str(first) in w and "every point labelled cloth" in w for w in run["warnings"])
    assert json.loads((seq_dir / "run.json").read_text())["downgrades"] == run["downgrades"]
    assert np.all(np.load(seq_dir / "labels" / "labels.000001.npy") == CLOTH)
    assert np.any(np.load(seq_dir / "labels" / "labels.000002.npy") != CLOTH)  # colour found skin there
    assert (seq_dir / "labels" / "appearance.npz").is_file() and not (seq_dir / "labels" / "geometry.npz").exists()

    again = fit_path(root, out, FitOptions(**OPTIONS))[0]  # a resumed run keeps the record
    assert again["reused"]["segmentation"] == 2 and again["downgrades"] == run["downgrades"]
    allcloth = fit_path(root, out.parent / "allcloth", FitOptions(**OPTIONS, all_cloth=True))[0]
    assert allcloth["downgrades"] == {}  # no colour is needed there


def test_strict_refuses_a_colourless_frame(dataset, fitted, tmp_path, capsys):
    (root, first), (out, _) = dataset, fitted
    with pytest.raises(UnderclothError, match=f"{first}: the scan has no vertex colours.*buff.*re-export"):
        fit_path(root, tmp_path / "fresh", FitOptions(**OPTIONS, strict=True))
    resumed = tmp_path / "resumed"
    shutil.copytree(out, resumed)
    assert main(["fit", str(root), "--out", str(resumed), "--model", "test", "--frames", "0:2", "--strict"]) == 2
    err = capsys.readouterr().err
    assert f"undercloth: error: {first}: the scan has no vertex colours" in err and "--frames" in err
    assert "Traceback" not in err
