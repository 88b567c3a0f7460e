"""A small headless ray-cast renderer for meshes with per-vertex colours (previews, heat maps).

One ray per pixel is cast (`toolkit.geometry.cast_rays`); colours are interpolated
with the hit's barycentric coordinates and shaded with a head light. No
display or GPU is needed. Coordinates may be in any unit (the camera is
framed on the mesh's bounding box); Y is up and the body faces +Z.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.geometry import cast_rays

VIEWS = {"front": 0.0, "left": 90.0, "side": 90.0, "back": 180.0, "right": 270.0}
BACKGROUND = (1.0, 1.0, 1.0)


def _image_size(size) -> tuple[int, int]:
    """(width, height) from an int height (width 3/4 of it) or a (width, height) pair."""
    if np.isscalar(size):
        return max(1, int(round(0.75 * int(size)))), int(size)
    w, h = size
    return int(w), int(h)


def view_azimuth(view) -> float:
    """Camera azimuth in degrees about +Y (0 = in front, on +Z) for a view name or a number."""
    if isinstance(view, str):
        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r}; use one of {', '.join(VIEWS)} or an angle in degrees")
        return VIEWS[view]
    return float(view)


def camera_rays(V: np.ndarray, size, view="front", fov_deg: float = 30.0, margin: float = 1.08):
    """Pinhole camera rays (H W, 3) origins and unit directions framing the bounding box of V (N, 3).

    Returns (origins, directions, width, height, eye (3,)).
    """
    width, height = _image_size(size)
    lo, hi = V.min(axis=0), V.max(axis=0)
    center = 0.5 * (lo + hi)
    az = np.deg2rad(view_azimuth(view))
    back = np.array([np.sin(az), 0.0, np.cos(az)])
    right = np.array([np.cos(az), 0.0, -np.sin(az)])
    up = np.array([0.0, 1.0, 0.0])
    half = 0.5 * (hi - lo)
    half_w = abs(half @ np.abs(right)) + 1e-9
    half_d = abs(half @ np.abs(back))
    tan_y = np.tan(np.deg2rad(fov_deg) / 2)
    tan_x = tan_y * width / height
    dist = margin * max(half[1] / tan_y, half_w / tan_x) + half_d
    eye = center + dist * back
    xs = (2 * (np.arange(width) + 0.5) / width - 1) * tan_x
    ys = (1 - 2 * (np.arange(height) + 0.5) / height) * tan_y
    gx, gy = np.meshgrid(xs, ys)
    d = gx.reshape(-1, 1) * right + gy.reshape(-1, 1) * up - back
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(eye, d.shape).copy(), d, width, height, eye


def render_mesh(V: np.ndarray, F: np.ndarray, vertex_colors: np.ndarray | None = None, size=640,
                view="front", background=BACKGROUND, ambient: float = 0.35) -> np.ndarray:
    """Render a mesh V (N, 3), F (M, 3) with per-vertex colours (N, 3) in [0, 1] (or uint8;
    None = light grey) to an (H, W, 3) uint8 image, seen from `view` ('front', 'side' = 'left',
    'back', 'right', or an azimuth in degrees), shaded by a light at the camera."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if vertex_colors is None:
        colors = np.full((V.shape[0], 3), 0.75)
    else:
        colors = np.asarray(vertex_colors, dtype=np.float64)
        if colors.max(initial=0.0) > 1.0:
            colors = colors / 255.0
    origins, dirs, width, height, _ = camera_rays(V, size, view)
    image = np.empty((height * width, 3))
    image[:] = background
    if F.shape[0]:
        hits = cast_rays(V, F, origins, dirs)
        m = hits.hit
        corners = colors[F[hits.face[m]]]
        albedo = np.einsum("rk,rkc->rc", hits.bary[m], corners)
        light = -dirs[m] + np.array([0.0, 0.35, 0.0])
        light /= np.linalg.norm(light, axis=1, keepdims=True)
        shade = ambient + (1 - ambient) * np.abs(np.einsum("rc,rc->r", hits.normal[m], light))
        image[m] = albedo * shade[:, None]
    return (np.clip(image, 0, 1).reshape(height, width, 3) * 255 + 0.5).astype(np.uint8)


def scalar_colors(values: np.ndarray, vmin: float | None = None, vmax: float | None = None,
                  cmap: str = "viridis", nan_color=(0.6, 0.6, 0.6), over_color=None) -> np.ndarray:
    """Per-vertex colours (N, 3) in [0, 1] mapping values (N,) through a matplotlib colour map; values above vmax
    in over_color when given (else the map's top colour)."""
    from matplotlib import colormaps

    values = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(values)
    lo = np.min(values[finite], initial=0.0) if vmin is None else vmin
    hi = np.max(values[finite], initial=1.0) if vmax is None else vmax
    x = np.clip((values - lo) / max(hi - lo, 1e-12), 0, 1)
    out = colormaps[cmap](np.where(finite, x, 0.0))[:, :3]
    out[~finite] = nan_color
    if over_color is not None:
        out[finite & (values > hi)] = over_color
    return out


def label_colors(labels: np.ndarray, palette=None) -> np.ndarray:
    """Per-vertex colours (N, 3) for integer labels (N,) (0 skin, 1 upper, 2 lower, 3 further, ...)."""
    pal = np.asarray(palette if palette is not None else
                     [(0.93, 0.72, 0.58), (0.20, 0.45, 0.85), (0.25, 0.65, 0.30), (0.85, 0.35, 0.20),
                      (0.60, 0.30, 0.70), (0.90, 0.80, 0.20)], dtype=np.float64)
    return pal[np.asarray(labels, dtype=np.int64) % pal.shape[0]]


def label_legend(names) -> list[tuple[str, tuple]]:
    """(name, rgb in [0, 1]) of label 0, 1, ... for a picture's legend, in label_colors' palette."""
    return [(str(n), tuple(label_colors(np.array([i]))[0])) for i, n in enumerate(names)]


def crop_to_content(image: np.ndarray, margin: int = 4) -> np.ndarray:
    """The (H, W, 3) uint8 image cut to the box around its non-white pixels, plus a margin."""
    ink = np.any(image < 250, axis=2)
    if not ink.any():
        return image
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    return image[max(rows[0] - margin, 0):rows[-1] + margin + 1, max(cols[0] - margin, 0):cols[-1] + margin + 1]


def save_panels(path: str | Path, panels: list[tuple[str, np.ndarray]], title: str,
                legend: list[tuple[str, tuple]] | None = None, columns: int | None = None) -> Path:
    """Write a PNG of rendered images in a grid, atomically: panels [(name, (H, W, 3) uint8)] each under its name,
    the title above and, when given, a colour legend [(name, rgb in [0, 1])] below; returns the path."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from toolkit.io_atomic import atomic_path

    cols = columns or len(panels)
    rows = -(-len(panels) // cols)
    fig = Figure(figsize=(2.4 * cols, 3.3 * rows + 0.6), layout="constrained")
    for n, (name, image) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, n + 1)
        ax.imshow(crop_to_content(image))
        ax.set_title(name, fontsize=9)
        ax.set_axis_off()
    fig.suptitle(title, fontsize=11)
    if legend:
        fig.legend(handles=[Patch(color=c, label=name) for name, c in legend], loc="outside lower center",
                   ncol=len(legend), fontsize=9, frameon=False)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    return path
