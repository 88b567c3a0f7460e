"""`undercloth model info`: what it prints and how it reports bad model files."""

import numpy as np
import pytest

from toolkit.body.model import load_model
from toolkit.cli import main


def _info(capsys, *args):
    rc = main(["model", "info", *args])
    out, err = capsys.readouterr()
    fields = dict(line.split(":", 1) for line in out.splitlines())
    return rc, {k: v.strip() for k, v in fields.items()}, err


@pytest.mark.parametrize("name", ["test", "female"])
def test_info_prints_the_model(capsys, name):
    rc, fields, _ = _info(capsys, name)
    m = load_model(name)
    assert rc == 0
    assert fields["vertices"] == str(m.n_vertices) and fields["faces"] == str(m.f.shape[0])
    assert fields["joints"].startswith("24 (pelvis") and fields["shape coefficients"] == "10"
    assert fields["pose correctives"] == "no" and fields["gender"] == name.replace("test", "neutral")
    assert "Anny" in fields["licence"] and "anny" in fields["source"]


def test_info_defaults_to_neutral_and_reads_paths(capsys, tmp_path):
    rc, fields, _ = _info(capsys)
    assert rc == 0 and fields["gender"] == "neutral" and fields["file"].endswith("neutral.npz")
    m = load_model("test")
    m.posedirs = np.zeros((m.n_vertices, 3, 207))
    m.save(tmp_path / "with_correctives.npz")
    rc, fields, _ = _info(capsys, str(tmp_path / "with_correctives.npz"))
    assert rc == 0 and fields["pose correctives"] == "yes"


def _bad_files(tmp_path):
    m = load_model("test")
    good = dict(v_template=m.v_template, f=m.f, shapedirs=m.shapedirs, J_regressor=m.J_regressor,
                weights=m.weights, parents=m.parents)
    np.savez(tmp_path / "inconsistent.npz", **dict(good, weights=m.weights[:-5]))
    np.savez(tmp_path / "nans.npz", **dict(good, shapedirs=np.where(m.shapedirs > 0.01, np.nan, m.shapedirs)))
    (tmp_path / "mesh.obj").write_text("v 0 0 0\n")
    return {"missing.npz": "not found", "mesh.obj": "unknown model format",
            "inconsistent.npz": "weights must be", "nans.npz": "NaN"}


def test_info_bad_input_names_the_file(capsys, tmp_path):
    for name, problem in _bad_files(tmp_path).items():
        rc, _, err = _info(capsys, str(tmp_path / name))
        assert rc == 2, name
        assert name in err and problem in err, err
