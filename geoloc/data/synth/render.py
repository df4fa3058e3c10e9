"""Analytic ray casting of a :class:`~geoloc.data.synth.scene.Room`, vectorized over pixels.

Pixel ``(u, v)`` casts the ray ``d_cam = ((u - cx) / fx, (v - cy) / fy, 1)`` (OpenCV
convention: integer pixel coordinates are pixel centres) from the camera centre; the ray
parameter of the first hit is then the depth along the optical axis (z-depth, as 7-Scenes
stores it). The room is hit from inside (nearest exit plane); every other box by the slab
test, only over its projected bounding rectangle, which keeps the cost near one pass over
the image. Colour is one nearest-texel lookup in a single atlas of baked (shaded) textures.

Which function to use: :class:`Renderer` (build once per scene and image size), then
:meth:`Renderer.render` with a camera-to-world rotation ``R`` and translation ``t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geoloc.data.synth.scene import UV_AXES, Room

__all__ = ["Frame", "Renderer"]

_NEAR = 1e-3


@dataclass
class Frame:
    """One rendered view: 8-bit BGR colour ``(H, W, 3)``, z-depth in metres ``(H, W)``, and
    for each of ``Room.groups`` the fraction of pixels showing it."""

    bgr: np.ndarray
    depth: np.ndarray
    group_fractions: dict[str, float]


class Renderer:
    """Ray caster for one scene at one image size with intrinsics ``K`` (3x3)."""

    def __init__(self, scene: Room, size: tuple[int, int], K: np.ndarray) -> None:
        width, height = size
        self.size = size
        self.K = np.asarray(K, float)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        uu, vv = np.meshgrid(np.arange(width), np.arange(height))
        self._rays = np.stack(
            [(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu, dtype=float)]
        ).astype(np.float32)
        room, objects = scene.boxes[0], scene.boxes[1:]
        self._room_lo = room.lo.astype(np.float32)
        self._room_hi = room.hi.astype(np.float32)
        self._lo = np.array([b.lo for b in objects], np.float32).reshape(-1, 3)
        self._hi = np.array([b.hi for b in objects], np.float32).reshape(-1, 3)
        corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, 8).T
        self._corners = np.where(corners[None], self._hi[:, None], self._lo[:, None]).astype(float)
        self._groups = list(scene.groups)
        self._build_atlas(scene)

    def _build_atlas(self, scene: Room) -> None:
        tables: dict[str, list] = {k: [] for k in ("off", "wu", "hv", "u0", "v0", "g")}
        texels, offset = [], 0
        for box in scene.boxes:
            for face, tex in enumerate(box.textures):
                axis = face // 2
                ua, va = UV_AXES[axis]
                hv, wu = tex.shape[:2]
                for key, val in zip(
                    tables,
                    (offset, wu, hv, box.lo[ua], box.lo[va], self._groups.index(box.group)),
                    strict=True,
                ):
                    tables[key].append(val)
                rgb8 = np.clip(np.rint(tex * 255.0), 0, 255).astype(np.uint8)
                texels.append(rgb8[..., ::-1].reshape(-1, 3))  # stored BGR, as cv2 writes
                offset += hv * wu
        self._atlas = np.concatenate(texels)
        self._off = np.array(tables["off"], np.int64)
        self._wu = np.array(tables["wu"], np.int64)
        self._hv = np.array(tables["hv"], np.int64)
        self._u0 = np.array(tables["u0"], np.float32)
        self._v0 = np.array(tables["v0"], np.float32)
        self._group = np.array(tables["g"], np.int64)
        self._inv_texel = np.float32(1.0 / scene.texel_m)

    def _visible_rects(self, R: np.ndarray, t: np.ndarray) -> list[tuple[int, int, int, int, int]]:
        """``(box, v0, v1, u0, u1)``: pixel rectangles of the objects not all behind the camera."""
        width, height = self.size
        cam = (self._corners - t) @ R  # world -> camera for row vectors: R^T (X - t)
        z = cam[..., 2]
        rects = []
        for b in range(len(self._lo)):
            if z[b].max() <= _NEAR:
                continue
            if z[b].min() <= _NEAR:
                rects.append((b, 0, height, 0, width))
                continue
            pu = self.K[0, 0] * cam[b, :, 0] / z[b] + self.K[0, 2]
            pv = self.K[1, 1] * cam[b, :, 1] / z[b] + self.K[1, 2]
            u0, u1 = max(0, int(np.floor(pu.min()))), min(width, int(np.ceil(pu.max())) + 1)
            v0, v1 = max(0, int(np.floor(pv.min()))), min(height, int(np.ceil(pv.max())) + 1)
            if u0 < u1 and v0 < v1:
                rects.append((b, v0, v1, u0, u1))
        return rects

    def render(self, R: np.ndarray, t: np.ndarray) -> Frame:
        """Render the view of the camera-to-world pose ``(R, t)`` (float arrays 3x3 and 3)."""
        R = np.asarray(R, float)
        t = np.asarray(t, float)
        o = t.astype(np.float32)
        # Channel-first (3, H, W) keeps every per-axis array contiguous: no small-axis reductions.
        d = np.einsum("ij,jhw->ihw", R.astype(np.float32), self._rays)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            inv = np.float32(1.0) / d
            exit_t = [
                (np.where(inv[k] > 0, self._room_hi[k], self._room_lo[k]) - o[k]) * inv[k]
                for k in range(3)
            ]
            axis = _argmin3(*exit_t)
            depth = np.minimum(np.minimum(exit_t[0], exit_t[1]), exit_t[2])
            side = np.choose(axis, inv) > 0
            face = 2 * axis + side
            for b, v0, v1, u0, u1 in self._visible_rects(R, t):
                inv_s = inv[:, v0:v1, u0:u1]
                t1 = [(self._lo[b, k] - o[k]) * inv_s[k] for k in range(3)]
                t2 = [(self._hi[b, k] - o[k]) * inv_s[k] for k in range(3)]
                near = [np.minimum(a, c) for a, c in zip(t1, t2, strict=True)]
                far = [np.maximum(a, c) for a, c in zip(t1, t2, strict=True)]
                t_near = np.maximum(np.maximum(near[0], near[1]), near[2])
                t_far = np.minimum(np.minimum(far[0], far[1]), far[2])
                sub = depth[v0:v1, u0:u1]
                hit = (t_near <= t_far) & (t_near > 0) & (t_near < sub)
                if not hit.any():
                    continue
                ax = _argmax3(near[0][hit], near[1][hit], near[2][hit])
                max_side = np.choose(ax, [inv_s[k][hit] for k in range(3)]) < 0
                sub[hit] = t_near[hit]
                face[v0:v1, u0:u1][hit] = 6 * (b + 1) + 2 * ax + max_side
        point = o[:, None, None] + depth * d
        axis = face % 6 // 2  # in-plane axes as in scene.UV_AXES: (z, y), (x, z), (x, y)
        uu = np.where(axis == 0, point[2], point[0])
        vv = np.where(axis == 1, point[2], point[1])
        iu = ((uu - self._u0[face]) * self._inv_texel).astype(np.int64)
        iv = ((vv - self._v0[face]) * self._inv_texel).astype(np.int64)
        wu = self._wu[face]
        np.clip(iu, 0, wu - 1, out=iu)
        np.clip(iv, 0, self._hv[face] - 1, out=iv)
        bgr = self._atlas[self._off[face] + iv * wu + iu]
        counts = np.bincount(self._group[face].ravel(), minlength=len(self._groups))
        fractions = {g: float(c) / face.size for g, c in zip(self._groups, counts, strict=True)}
        return Frame(bgr=bgr, depth=depth, group_fractions=fractions)


def _argmin3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Index (0, 1, 2) of the smallest of three arrays, elementwise (first on ties)."""
    return np.where((a <= b) & (a <= c), 0, np.where(b <= c, 1, 2))


def _argmax3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Index (0, 1, 2) of the largest of three arrays, elementwise (first on ties)."""
    return np.where((a >= b) & (a >= c), 0, np.where(b >= c, 1, 2))
