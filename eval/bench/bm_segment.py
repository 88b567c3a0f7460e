"""Benchmark of skin/garment segmentation on a synthetic dataset: label accuracy, per-class IoU, MRF time (medians).

    python -m eval.bench.bm_segment --data <synthetic root> [--fits <results root>] [--frames 5]

Per sequence: the appearance model is fitted on the first frame, then every
frame (up to --frames) is segmented with and without the semantic prior and
compared with the ground-truth labels. The registered template per frame is
`<fits>/<subject>/<seq>/registration/<seq>.<NNNNNN>.ply`; without --fits the
ground-truth posed body stands in when it is in the model's topology.
Errors on hands and feet count the scan points whose nearest template vertex
is in those groups. Times: the alpha-expansion solve alone and the whole
per-frame segmentation (nearest vertices, colour costs, solve), medians.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from toolkit.results import ResultsLayout
from toolkit.segment.appearance import CLASS_NAMES


def label_scores(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Accuracy, skin-vs-cloth accuracy and per-class IoU (classes present in either) of labels (P,) against truth (P,)."""
    iou = {}
    for c in np.union1d(np.unique(pred), np.unique(truth)):
        inter = np.count_nonzero((pred == c) & (truth == c))
        union = np.count_nonzero((pred == c) | (truth == c))
        iou[CLASS_NAMES[int(c)]] = inter / union
    return {"accuracy": float(np.mean(pred == truth)),
            "skin_cloth_accuracy": float(np.mean((pred == 0) == (truth == 0))), "iou": iou}


def template_for(seq, frame: int, fits: str | None) -> np.ndarray:
    """Registered template (N, 3) in metres of one frame, or the ground-truth posed body standing in for it."""
    from toolkit.scan import read_mesh

    if fits:
        path = ResultsLayout.of(fits, seq.subject, seq.name).registration(frame, "ply")
    else:
        path = seq.gt_body_path(frame)
    return read_mesh(path)[0] * seq.dataset.scale, path


VARIANTS = {"prior": (True, 1), "no_prior": (False, 1), "prior_refined": (True, None)}


def degrade_colours(scan, V: np.ndarray, extremities: np.ndarray, noise: float, extremity_noise: float,
                    seed: int) -> None:
    """Stress test: Gaussian RGB noise on every point, and on points nearest to hand/foot vertices extra noise
    and a random darkening (shadowed, poorly captured extremities), in place on scan.colors (P, 3)."""
    from toolkit.geometry import PointIndex

    rng = np.random.default_rng(seed)
    c = scan.colors + rng.normal(0, noise, scan.colors.shape)
    if extremity_noise > 0:
        ext = extremities[PointIndex(V).nearest(scan.points)[1]]
        shade = rng.uniform(0.4, 1.0, (int(ext.sum()), 1))
        c[ext] = c[ext] * shade + rng.normal(0, extremity_noise, (int(ext.sum()), 3))
    scan.colors = np.clip(c, 0, 1)


def bench_sequence(seq, model, spec: dict, n_frames: int, fits: str | None, refine_k: int,
                   colour_noise: float = 0.0, extremity_noise: float = 0.0) -> dict:
    """Segment the first frames of one sequence in every variant; scores, hand/foot errors and times."""
    from toolkit.body.parts import semantic_groups
    from toolkit.geometry import mesh_edges
    from toolkit.segment.appearance import fit_appearance
    from toolkit.segment.frame import frame_data, frame_unary, point_labels_from, solve_labels
    from toolkit.segment.prior import semantic_prior

    groups = semantic_groups(model)
    extremities = groups["hands"] | groups["feet"]
    parts = {"hands": groups["hands"], "feet": groups["feet"]}
    prior = semantic_prior(model, spec)
    edges = mesh_edges(model.f)
    margin = float(spec["refine_margin"])
    appearance = None
    rows = {name: [] for name in (*VARIANTS, "colour_only")}
    solve_s, frame_s = [], []
    part_err = {name: {p: [] for p in parts} for name in VARIANTS}
    for k, frame in enumerate(seq.frames[:n_frames]):
        scan = seq.load_scan(frame)
        V, path = template_for(seq, frame, fits)
        if V.shape[0] != model.n_vertices:
            raise SystemExit(f"{path}: {V.shape[0]} vertices, not the model's {model.n_vertices}; "
                             "pass --fits with registration results")
        if colour_noise > 0 or extremity_noise > 0:
            degrade_colours(scan, V, extremities, colour_noise, extremity_noise, frame)
        truth = seq.gt_labels(frame)[scan.source_index]
        if k == 0:
            appearance = fit_appearance(scan, V, groups, spec)
        t0 = time.perf_counter()
        data = frame_data(scan, V, appearance, max(refine_k, 1))
        truth = truth[data.valid]
        on_part = {p: mask[data.knn[:, 0]] for p, mask in parts.items()}
        for name, (use_prior, kk) in VARIANTS.items():
            unary = frame_unary(data, model.n_vertices, prior if use_prior else None, appearance.classes)
            t1 = time.perf_counter()
            result = solve_labels(unary, edges, float(spec["pairwise"]))
            if name == "prior":
                solve_s.append(time.perf_counter() - t1)
            pred = appearance.classes[point_labels_from(data, result.labels, kk or refine_k, margin)]
            if name == "prior":
                frame_s.append(time.perf_counter() - t0)
            rows[name].append(label_scores(pred, truth))
            for p, on in on_part.items():
                part_err[name][p].append(float(np.mean(pred[on] != truth[on])) if on.any() else 0.0)
        rows["colour_only"].append(label_scores(appearance.classes[np.argmin(data.costs, 1)], truth))
    return {"subject": seq.subject, "sequence": seq.name, "frames": len(rows["prior"]), "modes": appearance.n_modes,
            "mode_classes": [CLASS_NAMES[c] for c in appearance.mode_class],
            **{name: _mean_scores(r) for name, r in rows.items()},
            "part_error": {k: {p: float(np.mean(e)) for p, e in v.items()} for k, v in part_err.items()},
            "solve_s": solve_s, "frame_s": frame_s}


def _mean_scores(rows: list[dict]) -> dict:
    classes = sorted({c for r in rows for c in r["iou"]}, key=CLASS_NAMES.index)
    return {"accuracy": float(np.mean([r["accuracy"] for r in rows])),
            "skin_cloth_accuracy": float(np.mean([r["skin_cloth_accuracy"] for r in rows])),
            "iou": {c: float(np.mean([r["iou"][c] for r in rows if c in r["iou"]])) for c in classes}}


def print_summary(results: list[dict]) -> None:
    """Means over sequences per garment code and overall: accuracy and IoU per variant, hand/foot errors,
    and the median MRF solve time over all frames."""
    garments = sorted({r["sequence"].partition("_")[0] for r in results})
    for g in (*garments, None):
        rows = [r for r in results if g is None or r["sequence"].partition("_")[0] == g]
        print(f"summary {g or 'all'} ({len(rows)} sequences):")
        for name in (*VARIANTS, "colour_only"):
            classes = sorted({c for r in rows for c in r[name]["iou"]}, key=CLASS_NAMES.index)
            iou = " ".join(f"{c} {np.mean([r[name]['iou'][c] for r in rows if c in r[name]['iou']]):.3f}"
                           for c in classes)
            err = "".join(f"  {p} err {100 * np.mean([r['part_error'][name][p] for r in rows]):.2f}%"
                          for p in ("hands", "feet") if name in VARIANTS)
            print(f"  {name:14s} acc {100 * np.mean([r[name]['accuracy'] for r in rows]):.2f}%  IoU {iou}{err}")
    solve = np.concatenate([r["solve_s"] for r in results])
    frame = np.concatenate([r["frame_s"] for r in results])
    print(f"MRF solve median {1e3 * np.median(solve):.1f} ms (max {1e3 * solve.max():.1f} ms) over {solve.size} "
          f"frames; whole frame median {1e3 * np.median(frame):.0f} ms (machine shared)")


def main(argv: list[str] | None = None) -> int:
    from toolkit.body.model import load_model
    from toolkit.datasets import Dataset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset root with ground-truth labels (`undercloth synth`)")
    parser.add_argument("--fits", help="results root holding <subject>/<seq>/registration/")
    parser.add_argument("--model", help="body model (default: the subject's gender from dataset.json)")
    parser.add_argument("--frames", type=int, default=5, help="frames per sequence")
    parser.add_argument("--refine-k", type=int, default=None,
                        help="k of the prior_refined variant (default: the spec's refine_k, at least 4)")
    parser.add_argument("--colour-noise", type=float, default=0.0,
                        help="stress test: add Gaussian noise of this std to every RGB channel (0-1 scale)")
    parser.add_argument("--extremity-noise", type=float, default=0.0,
                        help="stress test: on hands and feet, darken by U(0.4, 1) and add noise of this std")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override settings of the spec's segmentation section, e.g. pairwise=2")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    ds = Dataset(args.data)
    spec = dict(ds.spec["segmentation"])
    for item in args.set:
        key, _, value = item.partition("=")
        if key not in spec:
            raise SystemExit(f"--set {item}: no setting {key!r} (settings: {', '.join(spec)})")
        spec[key] = type(spec[key])(value)
    refine_k = args.refine_k or max(int(spec["refine_k"]), 4)
    print(f"dataset {args.data} (spec {ds.kind}, segmentation {spec}); templates: "
          f"{args.fits + ' registration' if args.fits else 'ground-truth posed bodies (stand-in)'}; "
          f"refined variant k={refine_k}; colour noise {args.colour_noise}, extremity noise {args.extremity_noise}")
    results = []
    for seq in ds.sequences():
        model = load_model(args.model or ds.model_name(seq.subject))
        r = bench_sequence(seq, model, spec, args.frames, args.fits, refine_k, args.colour_noise,
                           args.extremity_noise)
        results.append(r)
        print(f"{seq.subject} {seq.name}: {r['frames']} frames, {r['modes']} modes {r['mode_classes']}")
        for name in (*VARIANTS, "colour_only"):
            sc = r[name]
            iou = " ".join(f"{c} {v:.3f}" for c, v in sc["iou"].items())
            extra = "".join(f"  {p} err {100 * e:.2f}%" for p, e in r["part_error"].get(name, {}).items())
            print(f"  {name:14s} acc {100 * sc['accuracy']:.2f}%  skin/cloth {100 * sc['skin_cloth_accuracy']:.2f}%"
                  f"  IoU {iou}{extra}")
        print(f"  median MRF solve {1e3 * np.median(r['solve_s']):.1f} ms, median frame "
              f"{1e3 * np.median(r['frame_s']):.1f} ms ({model.n_vertices} vertices)")
    print_summary(results)
    if args.json:
        from toolkit.io_atomic import write_json

        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
