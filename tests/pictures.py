"""Checks on the PNGs ``armata_jax.plot`` writes, read back as pixels."""

from __future__ import annotations

import os

import numpy as np


def read_png(path: str | os.PathLike) -> np.ndarray:
    """``(height, width, 3)`` RGB in [0, 1] of the PNG at ``path``."""
    import matplotlib.image

    return np.asarray(matplotlib.image.imread(path))[..., :3]


def pixels_of(rgb: np.ndarray, colour, tol: float = 0.02) -> int:
    """How many pixels of ``rgb`` are ``colour`` (RGB in [0, 1]) within ``tol``."""
    return int(np.sum(np.all(np.abs(rgb - np.asarray(colour)[:3]) < tol, axis=-1)))


def axes_frame(rgb: np.ndarray) -> tuple[int, int, int, int]:
    """``(left, right, top, bottom)`` pixel of the one axes' black frame: the
    rows and columns more than half dark."""
    dark = np.all(rgb < 0.2, axis=-1)
    rows = np.flatnonzero(dark.sum(1) > 0.5 * dark.shape[1])
    cols = np.flatnonzero(dark.sum(0) > 0.5 * dark.shape[0])
    assert rows.size >= 2 and cols.size >= 2, "no axes frame in the picture"
    return int(cols.min()), int(cols.max()), int(rows.min()), int(rows.max())


def check_plan_picture(path: str | os.PathLike, instance, min_side: int = 400) -> None:
    """``path`` is ``plot.plot_solution``'s picture of ``instance`` (one map):
    about square, at least ``min_side`` pixels a side, each agent's colour
    drawn (its star, flights and sweeps) and no other agent's, and every area's
    outline drawn at its place on the unit square."""
    import matplotlib

    rgb = read_png(path)
    height, width = rgb.shape[:2]
    assert min(height, width) >= min_side and abs(height - width) < 0.1 * width, rgb.shape
    m = int(np.asarray(instance.agents).shape[0])
    colours = matplotlib.colormaps["tab10" if m <= 10 else "tab20"]
    for a in range(m):
        assert pixels_of(rgb, colours(a % colours.N)) > 50, f"agent {a}'s colour is not drawn"
    grey = colours(7)[:3]  # antialiased black edges pass through tab10's grey
    for a in range(m, colours.N if m <= 10 else 0):
        if colours(a)[:3] != grey:
            assert pixels_of(rgb, colours(a)) < 5, f"colour {a} drawn for {m} agents"
    left, right, top, bottom = axes_frame(rgb)
    to_px = lambda x, y: (int(round(left + x * (right - left))), int(round(bottom - y * (bottom - top))))  # noqa: E731
    for (cx, cy), r in zip(np.asarray(instance.centers), np.asarray(instance.half_sizes)):
        # Points along the four sides; each has a drawn (not white) pixel within one pixel.
        for t in np.linspace(-0.8, 0.8, 5):
            for x, y in ((cx - r, cy + t * r), (cx + r, cy + t * r), (cx + t * r, cy - r), (cx + t * r, cy + r)):
                px, py = to_px(x, y)
                patch = rgb[py - 1:py + 2, px - 1:px + 2]
                assert patch.min() < 0.9, f"no outline of the area at ({cx:.3f}, {cy:.3f})"


def check_series_picture(path: str | os.PathLike, colours: list, min_size: tuple[int, int],
                         wide: bool = True, min_pixels: int = 20) -> None:
    """``path`` is a chart at least ``min_size`` (height, width) pixels, wider
    than high when ``wide``, with at least ``min_pixels`` pixels of each of
    ``colours`` (its series: lines, markers, legend entries)."""
    rgb = read_png(path)
    height, width = rgb.shape[:2]
    assert height >= min_size[0] and width >= min_size[1], rgb.shape
    assert not wide or width > height, rgb.shape
    for i, colour in enumerate(colours):
        assert pixels_of(rgb, colour) >= min_pixels, f"series {i}'s colour is not drawn"


def tab10(i: int) -> tuple:
    """Colour ``i`` of matplotlib's tab10: series ``i``'s in ``plot``'s charts of up to ten series."""
    import matplotlib

    return matplotlib.colormaps["tab10"](i)
