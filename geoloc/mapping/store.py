"""A scene map in memory (:class:`SceneMap`) and on disk (plain ``.npy`` arrays + ``manifest.json``).

On disk a map is a folder:

- ``manifest.json``: ``format`` (:data:`MAP_FORMAT`), ``geoloc_version``, ``scene``
  (dataset and name), ``source`` (``"depth"`` or ``"sfm"`` and where from), ``features``
  (:class:`~geoloc.mapping.features.FeatureOptions`), ``image_size`` (the working size the
  keypoints are at), ``intrinsics`` (``K`` at that size), ``frames`` (the map frames' image
  names), ``build`` (split, every, what was dropped), ``arrays`` (each file's shape and dtype)
  and ``checksum`` (SHA-256 over the arrays' bytes, in the order of :data:`ARRAYS`);
- ``poses.npy`` ``(F, 7)`` float64 camera-to-world ``[tx ty tz qx qy qz qw]``;
  ``offsets.npy`` ``(F + 1,)`` int64, frame ``i``'s keypoints are rows
  ``offsets[i]:offsets[i + 1]`` of ``keypoints.npy`` ``(K, 2)`` float32,
  ``descriptors.npy`` ``(K, D)`` uint8 and ``points.npy`` ``(K, 3)`` float32 (world, metres).

It is written into a temporary folder renamed into place (:func:`geoloc.io.atomic_directory`)
and read with ``np.load(allow_pickle=False)``. Reading checks everything: a missing,
truncated or altered file, a shape or dtype other than the manifest's, another map format or
geoloc version, another scene than asked for; each is a :class:`MapError` naming the file.

Which function to use: :meth:`SceneMap.save`, :meth:`SceneMap.load`;
:meth:`SceneMap.bytes_per_frame` for its size.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pypose as pp
import torch

from geoloc._version import __version__
from geoloc.io import atomic_directory, write_json
from geoloc.mapping.build import build_fields
from geoloc.mapping.features import FeatureOptions

__all__ = ["ARRAYS", "MAP_FORMAT", "MapError", "SceneMap"]

MAP_FORMAT = 1
ARRAYS = ("poses", "offsets", "keypoints", "descriptors", "points")
_DTYPES = {
    "poses": np.float64,
    "offsets": np.int64,
    "keypoints": np.float32,
    "descriptors": np.uint8,
    "points": np.float32,
}


class MapError(ValueError):
    """A map that cannot be used; the message names the file or argument and the problem."""

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path = Path(path)
        super().__init__(f"{path}: {problem}")


@dataclass
class SceneMap:
    """The map frames of a scene: poses, and per frame its keypoints, descriptors and 3D points."""

    scene: dict[str, str]  # {"dataset": ..., "scene": ...}
    source: dict[str, Any]  # {"kind": "depth" | "sfm", ...}
    features: FeatureOptions
    image_size: tuple[int, int]  # (width, height) of the keypoints' images
    intrinsics: np.ndarray  # (3, 3) float64 at image_size
    frames: list[str]
    poses: np.ndarray
    offsets: np.ndarray
    keypoints: np.ndarray
    descriptors: np.ndarray
    points: np.ndarray
    build_info: dict[str, Any] = field(default_factory=dict)  # split, every, what was dropped

    def __post_init__(self) -> None:
        f = len(self.frames)
        k = len(self.keypoints)
        checks = [
            (self.poses.shape == (f, 7), f"poses {self.poses.shape}, expected ({f}, 7)"),
            (self.offsets.shape == (f + 1,), f"offsets {self.offsets.shape}, expected ({f + 1},)"),
            (self.keypoints.shape == (k, 2), f"keypoints {self.keypoints.shape}"),
            (self.descriptors.shape[0] == k and self.descriptors.ndim == 2, "descriptors rows"),
            (self.points.shape == (k, 3), f"points {self.points.shape}, expected ({k}, 3)"),
            (self.intrinsics.shape == (3, 3), f"intrinsics {self.intrinsics.shape}"),
        ]
        for ok, what in checks:
            if not ok:
                raise ValueError(f"scene map: inconsistent arrays: {what}")
        if f and (
            self.offsets[0] != 0 or self.offsets[-1] != k or bool((np.diff(self.offsets) < 0).any())
        ):
            raise ValueError("scene map: offsets must rise from 0 to the number of keypoints")

    def __len__(self) -> int:
        return len(self.frames)

    def frame(self, i: int) -> slice:
        """The rows of map frame ``i`` in :attr:`keypoints`, :attr:`descriptors`, :attr:`points`."""
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    def pose_tensor(self) -> pp.LieTensor:
        """The map frames' camera-to-world poses, SE3 float64 ``(F,)``."""
        return pp.SE3(torch.from_numpy(self.poses))

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in ARRAYS}

    def nbytes(self) -> int:
        """The arrays' bytes (what the map costs in memory and, less a small header, on disk)."""
        return sum(a.nbytes for a in self.arrays().values())

    def bytes_per_frame(self) -> float:
        """:meth:`nbytes` per map frame."""
        return self.nbytes() / max(len(self), 1)

    # ------------------------------------------------------------------ building

    @classmethod
    def build(cls, dataset: str, root: str | os.PathLike, scene: str, **options: Any) -> SceneMap:
        """Build a scene's map (:mod:`geoloc.mapping.build`): ``split="train"``, ``every=16``,
        ``features="sift"`` (or ``"orb"``, or a :class:`FeatureOptions`), ``source="auto"``
        (``"depth"``, ``"sfm"``), ``depth_dir=None``, ``edge_tolerance``, ``sfm_radius_px``."""
        return cls(**build_fields(dataset, root, scene, **options))

    # ------------------------------------------------------------------ storing

    def manifest(self) -> dict[str, Any]:
        arrays = self.arrays()
        return {
            "format": MAP_FORMAT,
            "geoloc_version": __version__,
            "scene": dict(self.scene),
            "source": dict(self.source),
            "features": self.features.record(),
            "image_size": {"width": self.image_size[0], "height": self.image_size[1]},
            "intrinsics": self.intrinsics.tolist(),
            "frames": list(self.frames),
            "frame_count": len(self),
            "keypoints": len(self.keypoints),
            "bytes_per_frame": self.bytes_per_frame(),
            "build": dict(self.build_info),
            "arrays": {
                k: {"shape": list(a.shape), "dtype": str(a.dtype)} for k, a in arrays.items()
            },
            "checksum": _checksum(arrays),
        }

    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the map folder ``path`` atomically; an existing one is replaced only with
        ``overwrite``."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise MapError(path, "already exists (pass overwrite=True / --overwrite to replace it)")
        with atomic_directory(path) as tmp:
            for name, a in self.arrays().items():
                np.save(tmp / f"{name}.npy", np.ascontiguousarray(a), allow_pickle=False)
            write_json(tmp / "manifest.json", self.manifest())
        return path

    @classmethod
    def load(
        cls, path: str | os.PathLike, scene: str | None = None, dataset: str | None = None
    ) -> SceneMap:
        """Read the map folder ``path``; with ``scene`` (and ``dataset``), refuse a map of another."""
        path = Path(path)
        mpath = path / "manifest.json"
        if not mpath.is_file():
            raise MapError(
                path, "not a scene map: no manifest.json (build one with geoloc map build)"
            )
        try:
            m = json.loads(mpath.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise MapError(mpath, f"cannot read the manifest: {err}") from None
        if not isinstance(m, dict) or m.get("format") != MAP_FORMAT:
            got = m.get("format") if isinstance(m, dict) else None
            raise MapError(mpath, f"map format {got!r}, this geoloc reads format {MAP_FORMAT}")
        if m.get("geoloc_version") != __version__:
            raise MapError(
                mpath,
                f"built by geoloc {m.get('geoloc_version')!r}, this is {__version__}: rebuild it "
                "with geoloc map build",
            )
        where = m.get("scene", {})
        if scene is not None and where.get("scene") != scene:
            raise MapError(mpath, f"a map of scene {where.get('scene')!r}, not of {scene!r}")
        if dataset is not None and where.get("dataset") != dataset:
            raise MapError(mpath, f"a map of dataset {where.get('dataset')!r}, not of {dataset!r}")
        arrays = {}
        for name in ARRAYS:
            file = path / f"{name}.npy"
            try:
                a = np.load(file, allow_pickle=False)
            except (OSError, ValueError, EOFError) as err:
                raise MapError(
                    file, f"cannot read (missing, truncated or not .npy): {err}"
                ) from None
            want = m["arrays"].get(name, {})
            if list(a.shape) != want.get("shape") or a.dtype != _DTYPES[name]:
                raise MapError(
                    file,
                    f"shape {list(a.shape)} dtype {a.dtype}, the manifest says "
                    f"{want.get('shape')} {want.get('dtype')} (truncated or replaced?)",
                )
            arrays[name] = a
        if _checksum(arrays) != m.get("checksum"):
            raise MapError(
                path, "the arrays' checksum differs from the manifest's: a file was altered"
            )
        try:
            return cls(
                scene=dict(where),
                source=dict(m["source"]),
                features=FeatureOptions(**m["features"]),
                image_size=(int(m["image_size"]["width"]), int(m["image_size"]["height"])),
                intrinsics=np.array(m["intrinsics"], dtype=np.float64),
                frames=[str(f) for f in m["frames"]],
                build_info=dict(m.get("build", {})),
                **arrays,
            )
        except (KeyError, TypeError, ValueError) as err:
            raise MapError(mpath, f"inconsistent manifest: {err}") from None


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in ARRAYS:
        h.update(np.ascontiguousarray(arrays[name]).tobytes())
    return h.hexdigest()
