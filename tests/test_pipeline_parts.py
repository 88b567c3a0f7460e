"""Pipeline building blocks: frame selection, fusion unposing and sampling, the task executor, atomic writes."""

import numpy as np
import pytest

from toolkit.body import load_model
from toolkit.body.lbs import pose_body
from toolkit.errors import UnderclothError
from toolkit.executor import chunks, run_tasks
from toolkit.fusion import FusionScan, merge, sample_frames, unpose_frame
from toolkit.geometry import vertex_normals
from toolkit.io_atomic import atomic_path, write_json
from toolkit.pipeline import select_frames


def test_select_frames_slices_the_frame_list():
    frames = list(range(5, 125))
    assert select_frames(frames, None) == frames
    assert select_frames(frames, "0:60:3") == frames[0:60:3]
    assert select_frames(frames, "10:") == frames[10:]
    assert select_frames(frames, "-1") == [124]


@pytest.mark.parametrize("bad", ["a:b", "1:2:3:4", "200:300", "0:10:0"])
def test_select_frames_rejects_bad_specs(bad):
    with pytest.raises((UnderclothError, ValueError)):
        select_frames(list(range(100)), bad)


def test_sample_frames_one_every_period():
    assert sample_frames(list(range(1, 121)), 60, 1 / 3) == [1, 21, 41, 61, 81, 101]
    assert sample_frames(list(range(0, 120, 7)), 60, 1 / 3) == [0, 21, 42, 63, 84, 105]
    assert sample_frames([3], 60, 1 / 3) == [3]


def test_unpose_frame_recovers_rest_points_and_normals():
    model = load_model("test")
    rng = np.random.default_rng(3)
    posed = pose_body(model, rng.normal(scale=0.25, size=(24, 3)), np.array([0.3, 0.9, -0.2]))
    normals = vertex_normals(posed.vertices, model.f)
    offset = posed.vertices + 0.002 * normals
    rest, rest_n = unpose_frame(offset, normals, posed.vertices, posed.vertex_transforms)
    rest_normals = vertex_normals(posed.rest_vertices, model.f)
    assert np.abs(rest - posed.rest_vertices).max() < 0.004
    assert np.median(np.einsum("ij,ij->i", rest_n, rest_normals)) > 0.99


def test_merge_subsamples_and_keeps_attributes_aligned():
    parts = [FusionScan(np.full((50, 3), k, float), np.tile([0, 0, 1.0], (50, 1)), np.full(50, k),
                        None, np.full(50, k)) for k in range(3)]
    fused = merge(parts, max_points=60)
    assert fused.points.shape == (60, 3) and fused.colors is None
    assert np.array_equal(fused.points[:, 0], fused.labels) and np.array_equal(fused.frame, fused.labels)


def _square(x, y=0):
    return x * x + y


def test_run_tasks_keeps_item_order_in_processes():
    items = [(i, 1) for i in range(7)]
    assert run_tasks(_square, items, workers=2) == [i * i + 1 for i in range(7)]
    assert run_tasks(_square, items, workers=1) == [i * i + 1 for i in range(7)]
    assert chunks(range(7), 3) == [[0, 1, 2], [3, 4, 5], [6]]


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "result.json"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert list(tmp_path.iterdir()) == []
    write_json(target, {"a": np.float32(1.5)})
    assert target.read_text().strip().startswith("{") and list(tmp_path.iterdir()) == [target]


def test_all_cloth_ablation_takes_the_spec_all_cloth_weights():
    from toolkit.tasks import stage_weights
    from toolkit.specs import load_spec

    spec = load_spec("buff")
    assert stage_weights(spec, False) == spec["weights"]
    ablation = stage_weights(spec, True)
    assert ablation == {**spec["weights"], **spec["all_cloth_weights"]} and ablation["fit"] != 3
    assert ablation["outside"] == ablation["fit"] != spec["weights"]["outside"]
    refinement = stage_weights(spec, True, refinement=True)
    assert refinement == {**ablation, **spec["all_cloth_refine_weights"]}
    assert refinement["fit"] == refinement["outside"] > ablation["fit"] and refinement["detail"] < ablation["detail"]
    assert stage_weights(spec, False, refinement=True) == spec["weights"]  # the method's refinement: its own
    ablation["skin"] = -1.0
    assert spec["weights"]["skin"] == 100  # a copy
    assert stage_weights({"weights": {"fit": 3}, "all_cloth_weights": {}}, True) == {"fit": 3}


def test_all_cloth_ablation_takes_the_spec_all_cloth_solver_settings():
    from toolkit.specs import load_spec
    from toolkit.tasks import stage_settings

    spec = load_spec("buff")
    assert stage_settings(spec, False) is spec["solver"]
    ablation = stage_settings(spec, True)
    assert ablation == {**spec["solver"], **spec["all_cloth_solver"]}
    assert ablation["fit_sigma_m"] != spec["solver"]["fit_sigma_m"] == 0.005
    ablation["fit_sigma_m"] = -1.0
    assert spec["solver"]["fit_sigma_m"] == 0.005  # a copy


def test_fusion_start_shapes_follow_the_spec():
    from toolkit.specs import load_spec
    from toolkit.tasks import fusion_start_shapes

    betas = [np.array([1.0, 2.0]), np.array([3.0, 0.0])]
    starts = fusion_start_shapes({"start_shapes": ["mean", "registrations"]}, betas)
    assert np.array_equal(starts[0], [0.0, 0.0]) and np.array_equal(starts[1], [2.0, 1.0])
    assert load_spec("synthetic_buff")["fusion"]["start_shapes"] == ["mean", "registrations"]
    assert load_spec("synthetic_inria")["fusion"]["start_shapes"] == ["registrations"]


def test_fusion_mesh_keeps_the_first_start_within_the_margin(monkeypatch):
    """The fusion mesh's fit from the first start shape is kept unless another ends lower by more than
    fusion.start_margin of its energy; with margin 0 the lowest energy wins (the all-cloth ablation)."""
    from types import SimpleNamespace

    import toolkit.tasks as tasks
    from toolkit.specs import load_spec

    energy = {0.0: 1.0, 1.0: 0.95}  # start beta[0] -> the energy its fit ends at
    monkeypatch.setattr(tasks, "fit_fusion_mesh", lambda *a, beta: SimpleNamespace(
        beta=beta, energies={"total": energy[float(beta[0])]}))
    starts = [np.zeros(2), np.ones(2)]
    pick = lambda margin: float(tasks.fusion_mesh_from(None, None, None, {}, {}, starts, margin).beta[0])
    assert pick(0.1) == 0.0 and pick(0.0) == 1.0
    energy[1.0] = 0.5  # the first start failed
    assert pick(0.1) == 1.0
    assert load_spec("synthetic_buff")["fusion"]["start_margin"] == 0.1
    assert load_spec("synthetic_inria")["fusion"]["start_margin"] == 0.1  # one start there: no effect
