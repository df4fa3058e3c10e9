"""A scene: its train and test sequences, and the translation normalization of its poses.

Conventions: ``scene.sequences(split)`` returns camera-to-world poses whose translations are
normalized, ``(t - mean) / std``, with the mean and spread of the *training* split's
translations, whenever ``scene.translation_stats`` is not None (RobotCar, Cambridge and TUM
by default; 7-Scenes is never normalized, as in MapNet whose 7-Scenes stats are mean 0,
std 1). Rotations are never changed. By default (``translation_scale="isotropic"``) one
std serves all three axes, the root mean square of the per-axis (population) stds, so a
normalized trajectory is the metric one scaled rigidly and relative poses (VO, eqs. 3, 4, 6)
stay SE(3) motions. ``translation_scale="per_axis"`` z-scores each axis with its own
(sample) std, as MapNet does; that shears relative poses whenever the stds differ. ``scene.denormalize(poses)`` undoes it, in float64
(absolute UTM coordinates need more than float32's ~0.5 m resolution at 5e6 m).
The statistics are written once to ``cache_dir/translation_stats.json`` (keyed by the
training image list) so that a run can record exactly what it trained with; passing
``translation_stats=(mean, std)`` to :func:`~geoloc.data.registry.open_scene` uses given
numbers instead.

Splits never share a sequence: a sequence listed in two of a scene's split files (train and
test, validation and test, train and validation) is a :class:`DatasetError` naming the sequence
and both files, raised whichever split is read first. Test data is never trained or validated
on, and validation data is never trained on.

Which function to use:

- open any supported dataset: :func:`geoloc.data.registry.open_scene` (this module knows none
  of its subclasses)
- its frames: :meth:`Scene.sequences`; back to metres: :meth:`Scene.denormalize`
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Literal

import pypose as pp
import torch

from geoloc.data.errors import DatasetError
from geoloc.data.sequence import Sequence
from geoloc.geometry import affine_translation
from geoloc.geometry._validate import pose_data
from geoloc.io import write_json

__all__ = ["Scene", "Split", "TranslationScale", "isotropic_std"]

Split = Literal["train", "val", "test"]
TranslationScale = Literal["isotropic", "per_axis"]


def _check_split(split: str) -> None:
    if split not in ("train", "val", "test"):
        raise ValueError(f"split: expected 'train', 'val' or 'test', got {split!r}")


def image_stat(path: Path) -> os.stat_result:
    """``path.stat()`` of an image, or a :class:`DatasetError` naming it."""
    try:
        return path.stat()
    except OSError as err:
        raise DatasetError(path, f"cannot read the image ({err.strerror})") from None


def image_list_key(sequences: list[Sequence], extra: str = "") -> str:
    """The key of cached image statistics: a hash of ``extra`` and of each image's path (in
    order), size and modification time, so that an image rewritten in place is a new key."""
    h = hashlib.sha256(extra.encode())
    for seq in sequences:
        for path in seq.image_paths:
            st = image_stat(path)
            h.update(f"{path.resolve()}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
    return h.hexdigest()


class Scene(ABC):
    """One scene of a dataset; subclasses read the raw (metric) sequences of a split."""

    dataset: str = ""

    def __init__(
        self,
        root: str | Path,
        name: str,
        *,
        normalize_translation: bool,
        translation_stats: tuple[torch.Tensor, torch.Tensor] | None = None,
        translation_scale: TranslationScale = "isotropic",
        cache_dir: str | Path | None = None,
    ) -> None:
        self.root = Path(root)
        self.name = name
        if translation_scale not in ("isotropic", "per_axis"):
            raise ValueError(
                f"translation_scale: expected 'isotropic' or 'per_axis', got {translation_scale!r}"
            )
        self._scale = translation_scale
        if not self.root.is_dir():
            raise DatasetError(self.root, "dataset root folder does not exist")
        self._normalize = normalize_translation or translation_stats is not None
        self._given_stats = translation_stats
        self._cache_dir = Path(cache_dir) if cache_dir is not None else None
        self._raw: dict[str, list[Sequence]] = {}
        self._stats: tuple[torch.Tensor, torch.Tensor] | None = None
        self._splits_checked = False

    @property
    def cache_dir(self) -> Path:
        """Where statistics of this scene are cached (``<scene folder>/.geoloc_cache`` by default)."""
        return self._cache_dir if self._cache_dir is not None else self.default_cache_dir()

    @abstractmethod
    def default_cache_dir(self) -> Path: ...

    @abstractmethod
    def _read_split(self, split: Split) -> list[Sequence]:
        """The split's sequences with metric poses; raises :class:`DatasetError` on bad data."""

    def _split_listing(self, split: Split) -> tuple[list[str], Path] | None:
        """The sequence names ``split``'s file lists and that file, read without the frames;
        ``None`` when the file is missing (reading the split names it) or the dataset's splits
        are not files."""
        return None

    def _check_disjoint_splits(self) -> None:
        """:class:`DatasetError` if a sequence is listed in two splits (see the module doc)."""
        listings = {s: self._split_listing(s) for s in ("train", "val", "test")}
        for a, b in (("train", "test"), ("val", "test"), ("train", "val")):
            first, second = listings[a], listings[b]
            if first is None or second is None:
                continue
            shared = [n for n in first[0] if n in set(second[0])]
            if shared:
                why = (
                    "a test sequence must never be trained or validated on"
                    if b == "test"
                    else "a validation sequence must not be trained on"
                )
                raise DatasetError(
                    second[1],
                    f"sequence {shared[0]!r} is listed in both {first[1]} and {second[1]} "
                    f"({len(shared)} such sequence(s)); {why}",
                )

    def raw_sequences(self, split: Split) -> list[Sequence]:
        """The split's sequences with their poses as on disk (metres, not normalized)."""
        _check_split(split)
        if split not in self._raw:
            if not self.has_split(split):
                raise DatasetError(self.root, f"scene {self.name!r} has no {split} split")
            if not self._splits_checked:
                self._check_disjoint_splits()
                self._splits_checked = True
            seqs = self._read_split(split)
            if not seqs:
                raise DatasetError(self.root, f"scene {self.name!r} has no {split} sequences")
            names = [s.name for s in seqs]
            dup = {n for n in names if names.count(n) > 1}
            if dup:
                raise DatasetError(
                    self.root, f"{split} split lists sequence(s) {sorted(dup)} twice"
                )
            self._raw[split] = seqs
        return self._raw[split]

    def has_split(self, split: Split) -> bool:
        """Whether the scene defines ``split`` (every scene has train and test; "val" is optional)."""
        _check_split(split)
        return split != "val" or self._has_val()

    def _has_val(self) -> bool:
        return False

    def sequences(self, split: Split) -> list[Sequence]:
        """The split's sequences, translations normalized when :attr:`translation_stats` is set.

        ``split`` is "train", "test", or "val" where :meth:`has_split` says the scene has one
        (7-Scenes-format scenes with a ``ValSplit.txt``, as ``geoloc synth`` writes).
        """
        raw = self.raw_sequences(split)
        stats = self.translation_stats
        if stats is None:
            return raw
        mean, std = (s.to(torch.float64) for s in stats)
        return [
            seq.with_poses(affine_translation(seq.poses.double(), 1 / std, -mean / std))
            for seq in raw
        ]

    @property
    def translation_stats(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(mean (3,), std (3,))`` float64 of the training translations, or None."""
        if not self._normalize:
            return None
        if self._stats is None:
            self._stats = self._load_or_compute_stats()
        return self._stats

    def _load_or_compute_stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self._given_stats is not None:
            mean, std = (
                torch.as_tensor(s, dtype=torch.float64).reshape(3) for s in self._given_stats
            )
        else:
            train = self.raw_sequences("train")
            t = torch.cat([s.poses.tensor()[:, :3].to(torch.float64) for s in train])
            # Keyed by the positions themselves: edited pose files are never served stale.
            key = hashlib.sha256(
                f"translation/{self._scale}\0".encode() + t.numpy().tobytes()
            ).hexdigest()
            path = self.cache_dir / "translation_stats.json"
            cached = self._read_cached_stats(path, key)
            if cached is not None:
                return cached
            mean = t.mean(0)
            if self._scale == "isotropic":
                std = isotropic_std(t).expand(3).clone()
            else:
                std = t.std(0) if t.shape[0] > 1 else torch.ones(3, dtype=torch.float64)
            std = torch.where(std > 0, std, torch.ones_like(std))
            record = {
                "key": key,
                "frames": int(t.shape[0]),
                "mean": mean.tolist(),
                "std": std.tolist(),
            }
            try:
                write_json(path, record)
            except OSError as err:  # a read-only dataset still opens; the numbers are in memory
                warnings.warn(
                    f"{path}: could not cache translation statistics ({err}); pass cache_dir=",
                    stacklevel=2,
                )
        if not bool((std > 0).all()) or not bool(torch.isfinite(mean).all()):
            raise ValueError(
                f"translation_stats: std must be positive and finite, got {std.tolist()}"
            )
        return mean, std

    @staticmethod
    def _read_cached_stats(path: Path, key: str) -> tuple[torch.Tensor, torch.Tensor] | None:
        if not path.is_file():
            return None
        try:
            obj = json.loads(path.read_text())
            if obj.get("key") != key:
                return None
            return (
                torch.tensor(obj["mean"], dtype=torch.float64).reshape(3),
                torch.tensor(obj["std"], dtype=torch.float64).reshape(3),
            )
        except (ValueError, KeyError, TypeError, RuntimeError) as err:
            raise DatasetError(path, f"corrupt statistics cache ({err}); delete it") from None

    def denormalize(self, poses: pp.LieTensor) -> pp.LieTensor:
        """Undo the translation normalization (float64); the identity when there is none."""
        x = pose_data(poses, "poses").to(torch.float64)
        stats = self.translation_stats
        if stats is None:
            return pp.SE3(x)
        mean, std = (s.to(device=x.device, dtype=torch.float64) for s in stats)
        return affine_translation(pp.SE3(x), std, mean)


def isotropic_std(t: torch.Tensor) -> torch.Tensor:
    """One spread for the three axes of translations ``t (M, 3)``: the RMS of the population stds.

    Scaling by it keeps a trajectory's shape (the same factor on every axis).
    """
    return ((t - t.mean(0)) ** 2).sum(1).mean().sqrt() / 3**0.5
