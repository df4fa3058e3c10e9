"""What localizing returns and writes: one :class:`FramePose` per frame, a :class:`Trajectory`.

Conventions: poses are SE3 ``[tx, ty, tz, qx, qy, qz, qw]`` float64, camera-to-world, in metres
in the world frame of the scene the model was trained on (translations denormalized). Stamps
are as given, integers or float seconds (:mod:`geoloc.localize.stamps`); ``stamp_unit`` says
which (``"frame"``: integers, ``"us"``: seconds, written to the microsecond).

``OUT/`` receives all three files or none: they are written into a staging folder and moved
into ``OUT`` together when every write succeeded (:mod:`geoloc.localize.staging`):

- ``trajectory.txt``: TUM lines ``stamp tx ty tz qx qy qz qw``, one per localized frame (a
  frame that failed has no line); ``evo_traj tum OUT/trajectory.txt --plot`` shows it.
- ``frames.jsonl``: one JSON object per frame in input order (:meth:`FramePose.to_json`):
  ``index``, ``stamp`` (as given: an integer, or seconds as a JSON number), ``source`` (the image file, or the video or camera frame's index),
  ``pose`` (the 7 numbers, or null), ``raw_pose`` (before PGO), ``latency_ms``, ``window``
  (frames of the clip that predicted it), ``partial`` (that clip was shorter than the model's),
  ``clip`` (offline: which clip of the tiling), ``pgo`` (``"off"``, ``"converged"`` or why
  not), ``error`` (why the frame failed, else null), and for a model trained with
  ``model.uncertainty`` ``translation_scale_m`` and ``rotation_scale_deg``: the network's
  predicted scale of that frame's pose (before PGO) in metres and degrees
  (:func:`geoloc.evaluation.calibration.frame_scales`; null without uncertainty). With a scene
  map (only then) ``prior`` (the pose before refinement), ``refined``, ``inliers`` (null for a
  frame that failed before refinement), ``reason`` (why not refined, else null), ``matches``,
  ``inlier_ratio`` and ``reprojection_px`` follow (:func:`map_fields`).
- ``trajectory.png``: a top view of the positions (:func:`geoloc.reporting.plot_top_view`);
  with a map, refined frames are marked.

Which to use: :class:`Trajectory` (``Relocalizer.localize`` returns one; :meth:`Trajectory.write`);
:class:`TrajectoryWriter` writes frames as they come (a stream) in bounded memory.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import pypose as pp
import torch

from geoloc.io import OutputError, StampUnit, write_tum
from geoloc.localize.staging import Staging
from geoloc.localize.stamps import Stamp, stamp_key
from geoloc.reporting import plot_top_view

if TYPE_CHECKING:
    from geoloc.mapping import FrameRefinement

__all__ = ["FramePose", "Trajectory", "TrajectoryWriter", "frame_label", "map_fields"]


def frame_label(frame: object, index: int) -> str | int:
    """How a frame is named in errors and ``frames.jsonl``: its path, else its index."""
    return str(frame) if isinstance(frame, str | os.PathLike) else index


def _numbers(pose: pp.LieTensor | None) -> list[float] | None:
    return None if pose is None else [float(v) for v in pose.tensor().tolist()]


# trajectory.txt's second header line: what its stamps are
_STAMPS = {
    "frame": "stamps: integers, as given (frame numbers unless the caller gave others)",
    "us": "stamps: seconds as given, written to the microsecond",
}


def _finite(value: float | None) -> float | None:
    """A scale for JSON: null where it overflowed (JSON has no infinity)."""
    return value if value is None or math.isfinite(value) else None


@dataclass(frozen=True)
class FramePose:
    """One frame's result. ``pose`` is None when the frame failed (``error`` says why)."""

    index: int
    stamp: Stamp
    source: str | int
    pose: pp.LieTensor | None
    raw_pose: pp.LieTensor | None = None
    latency_ms: float = 0.0
    window: int = 0
    partial: bool = False
    clip: int | None = None
    pgo: str = "off"
    error: str | None = None
    translation_scale_m: float | None = None
    rotation_scale_deg: float | None = None
    # with a scene map (None without one): whether ``pose`` is the refined pose, the pose
    # before refinement (the prior), the refinement's inliers and why it was not refined
    refined: bool | None = None
    prior: pp.LieTensor | None = None
    inliers: int | None = None
    reason: str | None = None
    refinement: FrameRefinement | None = None

    @property
    def ok(self) -> bool:
        return self.pose is not None

    def to_json(self) -> dict[str, Any]:
        """The ``frames.jsonl`` object; ``stamp`` as given (an integer, or float seconds)."""
        return {
            "index": self.index,
            "stamp": self.stamp,
            "source": self.source,
            "pose": _numbers(self.pose),
            "raw_pose": _numbers(self.raw_pose),
            "latency_ms": round(self.latency_ms, 3),
            "window": self.window,
            "partial": self.partial,
            "clip": self.clip,
            "pgo": self.pgo,
            "error": self.error,
            "translation_scale_m": _finite(self.translation_scale_m),
            "rotation_scale_deg": _finite(self.rotation_scale_deg),
        } | self._map_json()

    def _map_json(self) -> dict[str, Any]:
        """The keys a frame refined against a map adds (none without a map)."""
        if self.refined is None:
            return {}
        r = self.refinement
        return {
            "prior": _numbers(self.prior),
            "refined": self.refined,
            "inliers": self.inliers,
            "reason": self.reason,
            "matches": None if r is None else r.matches,
            "inlier_ratio": None if r is None else r.record()["inlier_ratio"],
            "reprojection_px": None if r is None else r.record()["reprojection_px"],
        }


def map_fields(prior: pp.LieTensor | None, r: FrameRefinement | None) -> dict[str, Any]:
    """A :class:`FramePose`'s fields from a frame's refinement against the map (``r`` None:
    the frame failed before it could be refined)."""
    if r is None:
        return {"refined": False, "prior": prior, "inliers": None, "reason": None}
    return {
        "refined": r.refined,
        "prior": prior,
        "inliers": r.inliers,
        "reason": r.reason,
        "refinement": r,
    }


@dataclass(frozen=True)
class Trajectory:
    """Every frame's :class:`FramePose`, in input order, and how they were computed."""

    frames: list[FramePose]
    stamp_unit: StampUnit
    mode: str

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def poses(self) -> pp.LieTensor:
        """SE3 ``(M,)`` float64 of the localized frames (failed ones left out)."""
        rows = [f.pose.tensor() for f in self.frames if f.pose is not None]
        return pp.SE3(torch.stack(rows) if rows else torch.zeros(0, 7, dtype=torch.float64))

    @property
    def stamps(self) -> torch.Tensor:
        """``(M,)``, the stamps of :attr:`poses`: int64 integers, or float64 seconds (``"us"``)."""
        dtype = torch.int64 if self.stamp_unit == "frame" else torch.float64
        return torch.tensor([f.stamp for f in self.frames if f.ok], dtype=dtype)

    def write(self, out: str | os.PathLike, *, plot: bool = True) -> Path:
        """Write ``trajectory.txt``, ``frames.jsonl`` and ``trajectory.png`` into ``out``."""
        with TrajectoryWriter(out, self.stamp_unit, mode=self.mode, plot=plot) as writer:
            for frame in self.frames:
                writer.add(frame)
        return Path(out)


class TrajectoryWriter:
    """Writes frames into ``out`` as they come; the files appear when it closes without error.

    ``with TrajectoryWriter(out, stamp_unit) as w: w.add(frame_pose) ...``. ``frames.jsonl``
    goes to the staging folder line by line; each localized frame's stamp and pose are kept
    (64 bytes) for ``trajectory.txt`` and the plot, written at the end, and then the three
    files move into ``out`` together. On an exception (``KeyboardInterrupt`` included) or a
    failed write nothing of ``out`` changes (a folder it created is removed again); with no
    localized frame at all the writer raises ``ValueError`` and writes nothing.
    """

    def __init__(
        self, out: str | os.PathLike, stamp_unit: StampUnit, *, mode: str = "", plot: bool = True
    ) -> None:
        self.out = Path(out)
        if self.out.exists() and not self.out.is_dir():
            raise NotADirectoryError(f"--out {self.out}: exists and is not a folder")
        self.stamp_unit = stamp_unit
        self.mode = mode
        self.plot = plot
        self.count = 0
        self.failed = 0
        self.first_error: str | None = None
        # what trajectory.txt will hold, 64 bytes a frame: grown by doubling
        self._stamps = np.empty(1024, dtype=np.int64)
        self._poses = np.empty((1024, 7), dtype=np.float64)
        self._refined = np.zeros(1024, dtype=bool)
        self._mapped = False  # some frame was refined against a map (the plot marks them)
        self._kept = 0
        self._staging: Staging | None = None
        self._jsonl: IO[Any] | None = None

    def __enter__(self) -> TrajectoryWriter:
        staging = Staging(self.out).__enter__()
        try:
            self._jsonl = open(staging.path / "frames.jsonl", "x", encoding="utf-8")
        except BaseException as err:
            staging.__exit__(type(err), err, err.__traceback__)
            raise
        self._staging = staging
        return self

    def add(self, frame: FramePose) -> None:
        if self._jsonl is None:
            raise RuntimeError("TrajectoryWriter.add: use it inside a with block")
        key = stamp_key(frame.stamp, self.stamp_unit)
        try:
            self._jsonl.write(json.dumps(frame.to_json(), allow_nan=False) + "\n")
        except OSError as err:
            raise OutputError(f"--out {self.out}: cannot write frames.jsonl ({err})") from err
        self.count += 1
        if frame.pose is None:
            self.failed += 1
            if self.first_error is None:
                self.first_error = frame.error
            return
        if self._kept == len(self._stamps):
            self._stamps = np.resize(self._stamps, 2 * self._kept)
            self._poses = np.resize(self._poses, (2 * self._kept, 7))
            self._refined = np.resize(self._refined, 2 * self._kept)
        self._stamps[self._kept] = key
        self._poses[self._kept] = frame.pose.tensor().detach().cpu().double().numpy()
        self._refined[self._kept] = bool(frame.refined)
        self._mapped |= frame.refined is not None
        self._kept += 1

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        staging, jsonl = self._staging, self._jsonl
        assert staging is not None and jsonl is not None
        self._staging = self._jsonl = None
        try:
            if err is not None:
                return
            if not self._kept:
                raise ValueError(
                    f"no frame could be localized ({self.count} frames, all failed; the "
                    f"first: {self.first_error}); nothing written to {self.out}"
                )
            jsonl.flush()
            os.fsync(jsonl.fileno())
            poses = pp.SE3(torch.from_numpy(self._poses[: self._kept].copy()))
            write_tum(
                staging.path / "trajectory.txt",
                torch.from_numpy(self._stamps[: self._kept].copy()),
                poses,
                stamp_unit=self.stamp_unit,
                header=(
                    f"geoloc localize ({self.mode}): camera-to-world poses\n"
                    + _STAMPS[self.stamp_unit]
                ),
            )
            if self.plot:
                plot_top_view(
                    staging.path / "trajectory.png",
                    poses.tensor()[:, :3].numpy(),
                    title=f"{self._kept} frames ({self.mode})",
                    **({"refined": self._refined[: self._kept].copy()} if self._mapped else {}),
                )
            jsonl.close()
            staging.commit()
        except OSError as failure:
            raise OutputError(
                f"--out {self.out}: cannot write the results ({failure})"
            ) from failure
        finally:
            jsonl.close()
            staging.__exit__(kind, err, tb)
