"""Benchmarks: one module per subject, each a command that prints its figures (medians, ratios, errors).

    python -m eval.bench.bm_body       LBS forward and analytic Jacobians
    python -m eval.bench.bm_fit        the single-frame fit on frames made from the model (accuracy, time)
    python -m eval.bench.bm_geometry   closest points, KD-trees, normals, geodesics, scan I/O
    python -m eval.bench.bm_memory     peak memory of `undercloth fit` as the number of frames grows
    python -m eval.bench.bm_register   the registration stage as `undercloth fit` runs it
    python -m eval.bench.bm_scanner    point clouds, floors, turntables, far outliers, 1M points (accuracy, time)
    python -m eval.bench.bm_segment    skin/garment segmentation accuracy and MRF time
    python -m eval.bench.bm_synth      the synthetic scan generator
    python -m eval.bench.bm_tracking   whole sequences: per-frame errors, worst frame against the median, s per frame
"""
