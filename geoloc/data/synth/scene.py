"""The synthetic room: axis-aligned boxes with baked, textured and shaded faces.

World frame: x and z horizontal, y up, metres (right-handed: looking along +z, +x is on
the left); the room is the box ``[0, 8] x [0, 3] x [0, 6]``
(floor ``y = 0``). Every object is an axis-aligned box ``[lo, hi]``; box 0 is the room,
seen from inside, the others are seen from outside. Face ``f = 2 * axis + side`` of a box
lies at ``lo[axis]`` (side 0) or ``hi[axis]`` (side 1); its texture's columns run along
in-plane axis ``UV_AXES[axis][0]`` and rows along ``UV_AXES[axis][1]``, from ``lo``.
Shading is Lambertian with two fixed directional lights; since faces are flat it is one
factor per face, baked into the texture together with the colour.

Layout (the paper's hard cases are named in brackets):

- far wall (z = 6): two alcoves built from the same local boxes at x = 2 and x = 6
  [look-alike places], a poster between them; a cabinet in the corner at x = 0 and a
  pillar in the corner at x = 8, each distinct, so the way into each alcove differs;
- wall x = 0: bricks [repetitive]; wall x = 8: a staircase of identical steps
  [repetitive] and a poster; near wall (z = 0), ceiling and a floor strip along the near
  wall: flat [texture-less]; a table by the near wall; smoothly varying colours elsewhere.

The camera stays in :data:`FREE_LO` .. :data:`FREE_HI`, a box that no object enters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from geoloc.data.synth import textures
from geoloc.data.synth.config import SynthConfig

__all__ = [
    "ALCOVE_CENTRES_X",
    "FREE_HI",
    "FREE_LO",
    "ROOM_HI",
    "ROOM_LO",
    "UV_AXES",
    "Box",
    "Room",
    "alcove_point",
    "build_scene",
]

ROOM_LO = np.array([0.0, 0.0, 0.0])
ROOM_HI = np.array([8.0, 3.0, 6.0])
FREE_LO = np.array([1.2, 1.1, 1.4])
FREE_HI = np.array([6.8, 1.8, 4.5])
UV_AXES = ((2, 1), (0, 2), (0, 1))
ALCOVE_CENTRES_X = {"A": 2.0, "B": 6.0}
_ALCOVE_WALL_Z = 6.0
_LIGHTS = ((np.array([0.35, 1.0, -0.45]), 0.4), (np.array([-0.6, 0.2, 0.5]), 0.15))
_AMBIENT = 0.45

# Alcove boxes in alcove coordinates (x from the alcove centre, y up, z from the far wall).
_ALCOVE_BOXES = {
    "back": ((-0.6, 0.0, -0.04), (0.6, 2.4, 0.0)),
    "fin-left": ((-0.75, 0.0, -1.0), (-0.6, 2.4, 0.0)),
    "fin-right": ((0.6, 0.0, -1.0), (0.75, 2.4, 0.0)),
    "lintel": ((-0.75, 2.4, -1.0), (0.75, 2.6, 0.0)),
    "rug": ((-1.0, 0.0, -2.2), (1.0, 0.01, -0.04)),
    "pedestal": ((-0.25, 0.0, -0.5), (0.25, 0.8, -0.1)),
}
_STEPS = 8


@dataclass
class Box:
    """An axis-aligned box with one RGB float texture per face (``f = 2 * axis + side``)."""

    lo: np.ndarray
    hi: np.ndarray
    group: str
    textures: list[np.ndarray] = field(default_factory=list)


@dataclass
class Room:
    """The room (``boxes[0]``, seen from inside) and the objects in it."""

    boxes: list[Box]
    texel_m: float
    groups: list[str]


def alcove_point(name: str, local: np.ndarray) -> np.ndarray:
    """World coordinates of a point given in alcove ``name``'s coordinates."""
    return np.asarray(local, float) + np.array([ALCOVE_CENTRES_X[name], 0.0, _ALCOVE_WALL_Z])


def _rng(seed: int, *keys: int) -> np.random.Generator:
    # One independent stream per surface, so options never shift another surface's draws.
    return np.random.default_rng([seed, 1, *keys])


def _face_grid(
    lo: np.ndarray, hi: np.ndarray, face: int, texel: float, origin: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Texel centres of a face: in-plane metres ``u``, ``v``, 3D points relative to ``origin``."""
    axis, side = divmod(face, 2)
    ua, va = UV_AXES[axis]
    nu = max(1, int(np.ceil((hi[ua] - lo[ua]) / texel - 1e-9)))
    nv = max(1, int(np.ceil((hi[va] - lo[va]) / texel - 1e-9)))
    u = (np.arange(nu) + 0.5) * texel
    v = (np.arange(nv) + 0.5) * texel
    uu, vv = np.meshgrid(u, v)
    pts = np.empty((nv, nu, 3))
    pts[..., axis] = (hi if side else lo)[axis]
    pts[..., ua] = lo[ua] + uu
    pts[..., va] = lo[va] + vv
    return uu, vv, pts - origin


def _shade(face: int, inside: bool) -> float:
    axis, side = divmod(face, 2)
    normal = np.zeros(3)
    normal[axis] = 1.0 if (side == 0) == inside else -1.0
    light = sum(w * max(0.0, float(normal @ (d / np.linalg.norm(d)))) for d, w in _LIGHTS)
    return _AMBIENT + light


Painter = Callable[[int, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _paint_box(box: Box, texel: float, origin: np.ndarray, painter: Painter, inside: bool) -> None:
    for face in range(6):
        u, v, pts = _face_grid(box.lo, box.hi, face, texel, origin)
        rgb = painter(face, u, v, pts)
        box.textures.append(np.clip(rgb * _shade(face, inside), 0.0, 1.0).astype(np.float32))


def _regular(rng: np.random.Generator, pts: np.ndarray, base, amp: float, texel: float):
    """Smoothly varying colour with a fine grain: the default, informative surface."""
    rgb = textures.colour_field(rng, pts, np.asarray(base), amp)
    return rgb + textures.fine_noise(rng, pts.shape[:2], 0.1 / texel, 0.06)


def _paste_poster(
    rng: np.random.Generator, rgb: np.ndarray, u: np.ndarray, v: np.ndarray, rect
) -> np.ndarray:
    u0, u1, v0, v1 = rect
    cols = np.nonzero((u[0] >= u0) & (u[0] < u1))[0]
    rows = np.nonzero((v[:, 0] >= v0) & (v[:, 0] < v1))[0]
    pic = textures.poster(rng, (max(len(rows), 1), max(len(cols), 1)))
    if len(rows) and len(cols):
        rgb[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1] = pic
    return rgb


def _flatten(rgb: np.ndarray, flat, strength: float, mask: np.ndarray | None = None):
    w = strength if mask is None else strength * mask[..., None]
    return (1.0 - w) * rgb + w * np.asarray(flat, np.float32)


def _room(config: SynthConfig) -> Box:
    seed, texel = config.seed, config.texel_m
    flat_s = config.effective("textureless")
    rep_s = config.effective("repetitive")
    room = Box(ROOM_LO.copy(), ROOM_HI.copy(), "room")

    def paint(face: int, u, v, pts):
        rng = _rng(seed, 0, face)
        if face == 0:  # wall x = 0: bricks
            variation = rng.uniform(-0.22, 0.22, size=(40, 64, 3))
            base = np.array([0.62, 0.30, 0.22])
            field = textures.colour_field(rng, pts, np.zeros(3), 0.25)
            colours = base + (1.0 - rep_s) * variation
            rgb = textures.bricks(u, v, (0.25, 0.085), 0.012, colours, np.array([0.8, 0.78, 0.74]))
            return rgb + (1.0 - rep_s) * field
        if face == 1:  # wall x = 8
            rgb = _regular(rng, pts, (0.35, 0.45, 0.65), 0.35, texel)
            return _paste_poster(rng, rgb, u, v, (3.4, 4.7, 1.0, 2.1))
        if face == 2:  # floor, with a flat strip along the near wall
            rgb = _regular(rng, pts, (0.55, 0.45, 0.33), 0.3, texel)
            return _flatten(rgb, (0.5, 0.47, 0.44), flat_s, (v < 1.4).astype(np.float32))
        if face == 3:  # ceiling
            rgb = _regular(rng, pts, (0.8, 0.8, 0.78), 0.2, texel)
            return _flatten(rgb, (0.86, 0.86, 0.84), flat_s)
        if face == 4:  # near wall (z = 0)
            rgb = _regular(rng, pts, (0.6, 0.62, 0.45), 0.35, texel)
            rgb = _paste_poster(rng, rgb, u, v, (5.2, 6.6, 1.0, 2.0))
            return _flatten(rgb, (0.78, 0.76, 0.7), flat_s)
        rgb = _regular(rng, pts, (0.55, 0.5, 0.6), 0.3, texel)  # far wall (z = 6)
        return _paste_poster(rng, rgb, u, v, (3.35, 4.65, 1.0, 2.2))

    _paint_box(room, texel, np.zeros(3), paint, inside=True)
    return room


def _furniture(config: SynthConfig) -> list[Box]:
    seed, texel = config.seed, config.texel_m
    specs = [
        ("table", (2.4, 0.0, 0.2), (4.6, 0.75, 1.0), (0.3, 0.55, 0.3)),
        ("cabinet", (0.1, 0.0, 4.6), (0.8, 1.9, 5.9), (0.75, 0.55, 0.2)),
        ("pillar", (7.2, 0.0, 4.6), (7.9, 2.4, 5.9), (0.25, 0.6, 0.65)),
    ]
    boxes = []
    for k, (name, lo, hi, base) in enumerate(specs):
        box = Box(np.array(lo), np.array(hi), name)

        def paint(face, u, v, pts, k=k, base=base):
            rng = _rng(seed, 1, k, face)
            rgb = _regular(rng, pts, base, 0.4, texel)
            if u.shape[0] * texel > 0.5 and u.shape[1] * texel > 0.5:
                big = (0.1 * u.max(), 0.9 * u.max(), 0.15 * v.max(), 0.85 * v.max())
                rgb = _paste_poster(rng, rgb, u, v, big)
            return rgb

        _paint_box(box, texel, np.zeros(3), paint, inside=False)
        boxes.append(box)
    return boxes


def _stairs(config: SynthConfig) -> list[Box]:
    seed, texel = config.seed, config.texel_m
    rep_s = config.effective("repetitive")
    depth, rise, z0 = 0.275, 0.18, 0.8
    boxes = []
    for k in range(_STEPS):
        box = Box(
            np.array([7.0, 0.0, z0 + depth * k]),
            np.array([8.0, rise * (k + 1), z0 + depth * (k + 1)]),
            "stairs",
        )

        def paint(face, u, v, pts, k=k):
            rng = _rng(seed, 2, k, face)
            tint = (1.0 - rep_s) * rng.uniform(-0.25, 0.25, size=3)
            a = np.array([0.7, 0.68, 0.62]) + tint
            b = np.array([0.35, 0.3, 0.28]) + tint
            along = pts[..., 1] if face in (0, 1, 4, 5) else u
            return textures.stripes(along, 0.09, 0.55, a, b)

        _paint_box(box, texel, np.zeros(3), paint, inside=False)
        boxes.append(box)
    return boxes


def _alcoves(config: SynthConfig) -> list[Box]:
    seed, texel = config.seed, config.texel_m
    same = config.effective("lookalike")
    boxes = []
    per_instance: dict[str, list[Box]] = {}
    for i, name in enumerate(ALCOVE_CENTRES_X):
        origin = alcove_point(name, np.zeros(3))
        inst = []
        for j, (part, (lo, hi)) in enumerate(_ALCOVE_BOXES.items()):
            box = Box(origin + np.array(lo), origin + np.array(hi), f"alcove-{name}")

            # Instance A and a distinct design drawn for B, both in alcove coordinates.
            def paint(face, u, v, pts, i=i, j=j, part=part):
                rng = _rng(seed, 3, i, j, face)
                base = rng.uniform(0.25, 0.8, size=3)
                rgb = _regular(rng, pts, base, 0.5, texel)
                if part in ("back", "pedestal", "rug") and face in (2, 3, 4):
                    rect = (0.05 * u.max(), 0.95 * u.max(), 0.05 * v.max(), 0.95 * v.max())
                    rgb = _paste_poster(rng, rgb, u, v, rect)
                return rgb

            _paint_box(box, texel, origin, paint, inside=False)
            inst.append(box)
        per_instance[name] = inst
        boxes.extend(inst)
    for a, b in zip(per_instance["A"], per_instance["B"], strict=True):
        b.textures = [
            same * ta + (1.0 - same) * tb for ta, tb in zip(a.textures, b.textures, strict=True)
        ]
    return boxes


def build_scene(config: SynthConfig) -> Room:
    """The room of ``config`` (textures depend on the seed, strengths and ``texel_m`` only)."""
    boxes = [_room(config), *_furniture(config), *_stairs(config), *_alcoves(config)]
    groups = sorted({b.group for b in boxes})
    return Room(boxes=boxes, texel_m=config.texel_m, groups=groups)
