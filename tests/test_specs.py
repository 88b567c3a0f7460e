"""Data specs: shipped files load and validate; typos, wrong types and missing keys are errors naming key and file."""

import pytest
import yaml

from toolkit.errors import UnderclothError
from toolkit.specs import available_specs, load_spec, spec_dir


def test_shipped_specs_load():
    assert set(available_specs()) >= {"buff", "inria", "synthetic_buff", "synthetic_inria"}
    for kind in available_specs():
        spec = load_spec(kind)
        assert spec["kind"] == kind
        terms = {"skin", "outside", "fit", "cpl", "prior"}
        assert terms <= set(spec["weights"]) <= terms | {"joints"}
        assert spec["units"] in ("mm", "m") and spec["fps"] > 0


def test_buff_numbers():
    spec = load_spec("buff")
    assert spec["weights"] == {"skin": 100, "outside": 100, "fit": 3, "cpl": 1, "prior": 0.1, "joints": 0}
    assert spec["refine"]["skin_factor"] == 10
    assert spec["fusion"]["sample_period_s"] == pytest.approx(1 / 3)
    assert spec["units"] == "mm" and spec["fps"] == 60 and spec["colour"] is True
    assert list(spec["subjects"]) == ["00005", "00032", "00057", "00096", "00114", "03223"]
    assert set(spec["garments"]) == {"shortlong", "shortshort"}
    assert spec["actions"] == ["tilt_twist_left", "hips", "shoulders_mill"]
    assert spec["eval"]["metric"] == "gt_to_estimate"


def test_inria_overrides_and_inherits():
    spec = load_spec("inria")
    assert spec["colour"] is False
    assert spec["weights"]["skin"] == 100 and spec["weights"]["fit"] == 1 and spec["weights"]["outside"] == 100
    assert spec["eval"]["correspondence_sets"] == 10 and spec["eval"]["paper"] == {}
    assert spec["refine"] == dict(load_spec("buff")["refine"], free_pose=True, detail=0)
    synth = load_spec("synthetic_inria")
    assert synth["synthetic"] is True and synth["weights"] == spec["weights"] and synth["subjects"] == {}


def _write(tmp_path, name, data):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["weights"].update(skn=1), "unknown key 'weights.skn'; did you mean 'skin'"),
    (lambda d: d.update(fsp=60), "unknown key 'fsp'; did you mean 'fps'"),
    (lambda d: d.update(fps="sixty"), "key 'fps': expected a number"),
    (lambda d: d.update(colour="yes"), "key 'colour': expected a bool"),
    (lambda d: d.update(units="inch"), "key 'units': 'inch' is not one of"),
    (lambda d: d["weights"].update(fit=-1), "key 'weights.fit': -1 is below"),
    (lambda d: d["weights"].pop("prior"), "missing required key 'weights.prior'"),
    (lambda d: d.pop("fps"), "missing required key 'fps'"),
    (lambda d: d["subjects"].update({5: {"gender": "male"}}), "quote ids"),
    (lambda d: d["subjects"].update({"00001": {"gendr": "male"}}), "unknown key 'subjects.00001.gendr'"),
    (lambda d: d["subjects"].update({"00001": {"gender": "other"}}), "is not one of female, male"),
    (lambda d: d.update(actions="hips"), "key 'actions': expected a list"),
])
def test_bad_spec_names_key_and_file(tmp_path, edit, message):
    data = yaml.safe_load((spec_dir() / "buff.yaml").read_text())
    edit(data)
    path = _write(tmp_path, "mine", data)
    with pytest.raises(UnderclothError, match=message) as err:
        load_spec(path)
    assert str(path) in str(err.value)


def test_extends_beside_and_shipped(tmp_path):
    path = _write(tmp_path, "child", {"extends": "buff", "name": "child", "weights": {"fit": 5}})
    spec = load_spec(path)
    assert spec["weights"]["fit"] == 5 and spec["weights"]["skin"] == 100
    assert spec["subjects"] == load_spec("buff")["subjects"]
    grand = _write(tmp_path, "grand", {"extends": "child", "name": "grand", "garments": {"minimal": "none"}})
    spec = load_spec(grand)
    assert spec["weights"]["fit"] == 5 and spec["garments"] == {"minimal": "none"}


def test_schema_defaults_fill_absent_keys(tmp_path):
    data = yaml.safe_load((spec_dir() / "buff.yaml").read_text())
    for key in ("all_cloth_weights", "all_cloth_solver", "initialisation"):
        data.pop(key)
    for key in ("fit_sigma_m", "iterations_free_warm", "free_form_pose"):
        data["solver"].pop(key)
    data["solver"]["iterations_free"] = 7
    spec = load_spec(_write(tmp_path, "bare", data))
    assert spec["all_cloth_weights"] == {} == spec["all_cloth_solver"] and spec["weights"]["joints"] == 0
    assert spec["initialisation"] == {"landmarks": False, "smooth_s": 0}
    assert spec["solver"]["fit_sigma_m"] is None and spec["solver"]["free_form_pose"] is True
    assert spec["solver"]["fit_sigma_part_m"] == {}
    assert spec["solver"]["iterations_free_warm"] == 7
    assert load_spec("buff")["solver"]["iterations_free_warm"] == 2


def test_extends_typo_in_parent_names_parent(tmp_path):
    _write(tmp_path, "parent", {"extends": "buff", "name": "p", "weigths": {}})
    child = _write(tmp_path, "kid", {"extends": "parent", "name": "c"})
    with pytest.raises(UnderclothError, match="parent.yaml: unknown key 'weigths'"):
        load_spec(child)


def test_extends_loop_and_unknown_kind(tmp_path):
    _write(tmp_path, "a", {"extends": "b", "name": "a"})
    b = _write(tmp_path, "b", {"extends": "a", "name": "b"})
    with pytest.raises(UnderclothError, match="loop"):
        load_spec(b)
    with pytest.raises(UnderclothError, match="no data spec 'bufff'; known kinds: buff"):
        load_spec("bufff")
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(UnderclothError, match="not valid YAML"):
        load_spec(bad)


def test_load_spec_returns_independent_copies():
    a = load_spec("buff")
    a["weights"]["skin"] = -5
    assert load_spec("buff")["weights"]["skin"] == 100
