"""Procedural surface textures, sampled once per scene into texel images.

A texture is an ``(h, w, 3)`` float32 RGB image in ``[0, 1]`` laid over one box face: texel
``(i, j)`` covers the square ``[j, j+1) x [i, i+1)`` times ``texel_m`` metres, measured from
the face's lower corner along its two in-plane axes (see :mod:`geoloc.data.synth.scene`).
Functions here take the texel centres either as in-plane metres ``(u, v)`` or as 3D points
``(h, w, 3)`` (for colour fields that run continuously over several faces) and draw from a
``numpy.random.Generator``, so a scene is a pure function of its seed.

Which function to use:

- smoothly varying colour (tells places apart, as the learned relocalizer needs):
  :func:`colour_field`, plus :func:`fine_noise` for the grain that VO feeds on
- a distinctive picture: :func:`poster`
- tiled patterns (the repetitive hard case): :func:`bricks`, :func:`stripes`
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["bricks", "colour_field", "fine_noise", "poster", "stripes"]


def colour_field(
    rng: np.random.Generator,
    points: np.ndarray,
    base: np.ndarray,
    amplitude: float,
    waves: int = 4,
    wavelength: tuple[float, float] = (1.5, 6.0),
) -> np.ndarray:
    """``base`` plus a sum of ``waves`` random 3D sinusoids (random colour per wave)."""
    out = np.broadcast_to(np.asarray(base, np.float32), (*points.shape[:-1], 3)).copy()
    for _ in range(waves):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        lam = rng.uniform(*wavelength)
        phase = rng.uniform(0, 2 * np.pi)
        colour = rng.uniform(-1.0, 1.0, size=3).astype(np.float32)
        wave = np.sin(points @ direction * (2 * np.pi / lam) + phase).astype(np.float32)
        out += (amplitude / waves) * wave[..., None] * colour
    return out


def fine_noise(
    rng: np.random.Generator, shape: tuple[int, int], cell_texels: float, amplitude: float
) -> np.ndarray:
    """Grey value noise ``(h, w, 1)`` with blobs about ``cell_texels`` texels wide, zero mean."""
    h, w = shape
    gh, gw = max(2, int(np.ceil(h / cell_texels)) + 1), max(2, int(np.ceil(w / cell_texels)) + 1)
    grid = rng.uniform(-amplitude, amplitude, size=(gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_LINEAR)[..., None]


def poster(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A saturated random picture ``(h, w, 3)``: blurred colour cells, two discs, a frame."""
    h, w = shape
    cells = rng.uniform(0.0, 1.0, size=(int(rng.integers(3, 6)), int(rng.integers(3, 6)), 3))
    img = cv2.resize(cells.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(2):
        cy, cx = rng.uniform(0.2, 0.8) * h, rng.uniform(0.2, 0.8) * w
        r = rng.uniform(0.12, 0.3) * min(h, w)
        disc = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        img[disc] = rng.uniform(0.0, 1.0, size=3)
    border = max(1, min(h, w) // 14)
    frame = np.ones((h, w), bool)
    frame[border:-border, border:-border] = False
    img[frame] = rng.uniform(0.0, 0.25, size=3)
    return np.clip(img, 0.0, 1.0)


def bricks(
    u: np.ndarray,
    v: np.ndarray,
    brick: tuple[float, float],
    mortar_m: float,
    brick_colours: np.ndarray,
    mortar_colour: np.ndarray,
) -> np.ndarray:
    """Running-bond bricks of ``brick = (length, height)`` metres over in-plane ``(u, v)``.

    ``brick_colours`` ``(rows, cols, 3)`` colours brick ``(row, col)`` (indices wrap), so
    one colour everywhere gives a perfectly periodic wall.
    """
    length, height = brick
    row = np.floor(v / height).astype(np.int64)
    shifted = u + 0.5 * length * (row % 2)
    col = np.floor(shifted / length).astype(np.int64)
    rows, cols = brick_colours.shape[:2]
    out = brick_colours[row % rows, col % cols].astype(np.float32)
    in_mortar = ((v - row * height) < mortar_m) | ((shifted - col * length) < mortar_m)
    out[in_mortar] = mortar_colour
    return out


def stripes(
    v: np.ndarray, period_m: float, duty: float, colour_a: np.ndarray, colour_b: np.ndarray
) -> np.ndarray:
    """Bands across ``v``: ``colour_a`` for the first ``duty`` of each period, else ``colour_b``."""
    band = np.mod(v, period_m) < duty * period_m
    return np.where(band[..., None], colour_a, colour_b).astype(np.float32)
