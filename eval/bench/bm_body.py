"""Benchmark of the body model: LBS forward and the full analytic Jacobian (medians, ms).

    python -m eval.bench.bm_body [--model neutral] [--repeats 30]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def median_ms(fn, repeats: int) -> tuple[float, float]:
    """Median wall and process-CPU times of fn() in milliseconds over `repeats` runs (after one warm-up)."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def main(argv: list[str] | None = None) -> int:
    from toolkit.body.jacobians import body_jacobian
    from toolkit.body.lbs import pose_body
    from toolkit.body.model import load_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="neutral", help="shipped model name or model file")
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args(argv)
    model = load_model(args.model)
    rng = np.random.default_rng(0)
    pose = rng.normal(size=(model.n_joints, 3)) * 0.3
    trans, beta = rng.normal(size=3) * 0.1, rng.normal(size=model.n_betas)
    template = model.rest_shape(beta) + rng.normal(size=(model.n_vertices, 3)) * 1e-3
    print(f"model {args.model}: {model.n_vertices} vertices, {model.n_joints} joints, {model.n_betas} betas, "
          f"pose correctives {'yes' if model.posedirs is not None else 'no'}")
    rows = [
        ("LBS forward (pose_body)", lambda: pose_body(model, pose, trans, beta)),
        ("LBS forward, free template", lambda: pose_body(model, pose, trans, beta, template)),
        ("full Jacobian (body_jacobian)", lambda: body_jacobian(model, pose, trans, beta)),
        ("full Jacobian, free template", lambda: body_jacobian(model, pose, trans, beta, template, True)),
    ]
    for name, fn in rows:
        wall, cpu = median_ms(fn, args.repeats)
        print(f"{name:32s} median {wall:8.2f} ms wall, {cpu:8.2f} ms CPU  ({args.repeats} runs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
