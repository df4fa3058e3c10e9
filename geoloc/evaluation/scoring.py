"""Scoring any method's poses against ground truth with geoloc's metrics (``geoloc score``).

Estimates and ground truth are files in one of two formats, or (ground truth) a scene:

- TUM trajectories ``timestamp tx ty tz qx qy qz qw`` (camera-to-world; :mod:`geoloc.io.tum`):
  one file, or a folder of them, one per sequence named by the file's stem, as ``geoloc eval``
  writes ``predictions/`` and ``ground_truth/``. Frames are matched by sequence and timestamp.
  Stamps units: a ground-truth file whose stamps are all integers (``17``, as eval writes a
  7-Scenes sequence) is keyed by frame number, any other in seconds (to the microsecond); a
  scene by its own unit. Estimates whose stamps cannot be in the ground truth's unit are
  refused rather than matched by coincidence: a stamp that is not a whole number against frame
  numbers, or only whole numbers against seconds with fractions.
- image-name pose lists ``name qw qx qy qz tx ty tz [extra]`` (world-to-camera, as hloc writes
  and pseudo-ground-truth releases ship; :mod:`geoloc.io.pose_list`). Frames are matched by
  name. As ground truth, a list's sequences are the first folder of each name.
- a scene (``dataset``, ``root``, ``scene``): the frames of its test split (or ``split``), with
  the poses on disk. A frame is named by its image path relative to the scene folder
  (``seq-03/frame-000012.color.png``, 7-Scenes' own names) and, in a scene ``geoloc import``
  wrote, also by its source name (``seq3/000012.jpg``); TUM estimates match its sequences by
  name and its frames by stamp. With ``source_frame=True`` the estimates are in the imported
  scene's source frame (another tool ran on the same COLMAP model or capture) and are first
  scaled and rotated as the import did (:func:`geoloc.data.importing.to_scene_frame`).

Every ground-truth frame is scored: a frame without an estimate counts as a failure, with
infinite errors (it misses every recall threshold; medians stay finite while fewer than half
the frames are missing). ``metrics.json`` holds what ``geoloc eval`` writes for the same frames
(:func:`geoloc.evaluation.metrics.summarize`: medians, means, recall at 5 cm / 5 deg, 10 cm /
10 deg and more, the max-of-cm-and-deg error) plus ``missing`` (frames without an estimate),
``estimated``, ``unmatched_estimates`` (estimates of frames not in the ground truth, such as
training frames) and ``translation_unit``; an infinite value is written as ``null``. The
report and plots are :mod:`geoloc.reporting`'s, as for ``geoloc eval``.

Which function to use: :func:`score` -> :class:`Scoring`; :func:`finite_or_null` for JSON.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any, Literal

import pypose as pp
import torch

from geoloc.data import open_scene
from geoloc.data.importing import read_import_record, source_names, to_scene_frame, translation_unit
from geoloc.data.importing.record import world_change
from geoloc.data.scene import Split
from geoloc.evaluation.metrics import frame_errors, summarize
from geoloc.io import (
    FormatError,
    StampUnit,
    format_stamp,
    looks_like_pose_list,
    read_pose_list,
    read_text_utf8,
    read_tum,
    write_json,
)
from geoloc.reporting import SequenceErrors, write_evaluation_report

__all__ = ["Scoring", "finite_or_null", "score"]

EstimateFormat = Literal["auto", "tum", "list"]
_INTEGER = re.compile(r"[+-]?\d+")


@dataclass(frozen=True)
class _TruthSequence:
    name: str
    poses: pp.LieTensor
    stamps: torch.Tensor
    stamp_unit: StampUnit
    names: list[list[str]] | None  # per frame, the names it may be given (None: stamps only)


@dataclass(frozen=True)
class _Estimates:
    named: dict[str, torch.Tensor] | None  # name -> pose row (7,)
    files: dict[str, Path]  # TUM files by sequence name (file stem)


@dataclass(frozen=True)
class Scoring:
    """What :func:`score` computed: ``metrics`` (``metrics.json``, infinities as ``inf``),
    per-sequence ``errors`` ``(translation, rotation_deg)`` float64 with ``inf`` where a frame
    has no estimate, and ``sequences`` as the reports draw them (NaN there)."""

    metrics: dict[str, Any]
    errors: dict[str, tuple[torch.Tensor, torch.Tensor]]
    sequences: dict[str, SequenceErrors]


def _tum_files(path: Path, what: str) -> dict[str, Path]:
    if path.is_dir():
        files = sorted(path.glob("*.txt"))
        if not files:
            raise FileNotFoundError(f"{what} {path}: no .txt trajectory files in the folder")
        for f in files:
            if looks_like_pose_list(f):
                raise FormatError(
                    f, "a pose list in a folder of TUM trajectories; give the file itself"
                )
        return {f.stem: f for f in files}
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: no such file or folder")
    return {path.stem: path}


def _is_list(path: Path, format: EstimateFormat) -> bool:
    if format not in ("auto", "tum", "list"):
        raise ValueError(f"--format: expected 'auto', 'tum' or 'list', got {format!r}")
    if format != "auto":
        return format == "list"
    return path.is_file() and looks_like_pose_list(path)


def _read_estimates(path: Path, format: EstimateFormat) -> _Estimates:
    if _is_list(path, format):
        if not path.is_file():
            raise FileNotFoundError(f"--estimates {path}: no such file")
        names, poses = read_pose_list(path)
        return _Estimates(dict(zip(names, poses.tensor(), strict=True)), {})
    return _Estimates(None, _tum_files(path, "--estimates"))


def _truth_from_files(path: Path) -> list[_TruthSequence]:
    if path.is_file() and looks_like_pose_list(path):
        names, poses = read_pose_list(path)
        groups: dict[str, list[int]] = {}
        for i, name in enumerate(names):
            groups.setdefault(name.split("/", 1)[0] if "/" in name else "all", []).append(i)
        return [
            _TruthSequence(
                seq,
                pp.SE3(poses.tensor()[rows]),
                torch.arange(len(rows), dtype=torch.int64),
                "frame",
                [[names[i]] for i in rows],
            )
            for seq, rows in groups.items()
        ]
    out = []
    for seq, file in _tum_files(path, "--ground-truth").items():
        unit: StampUnit = "frame" if _integer_stamps(file) else "us"
        stamps, poses = read_tum(file, stamp_unit=unit)
        out.append(_TruthSequence(seq, poses, stamps, unit, None))
    return out


def _truth_from_scene(dataset: str, root: Path, scene: str, split: Split) -> list[_TruthSequence]:
    s = open_scene(dataset, root, scene)
    scene_dir = root / scene
    alias = {image: source for source, image in source_names(scene_dir).items()}
    out = []
    for seq in s.raw_sequences(split):
        names = []
        for path in seq.image_paths:
            base = scene_dir if path.is_relative_to(scene_dir) else root
            rel = path.relative_to(base).as_posix()
            names.append([rel, alias[rel]] if rel in alias else [rel])
        poses = pp.SE3(seq.poses.tensor().double())
        out.append(_TruthSequence(seq.name, poses, seq.stamps, seq.stamp_unit, names))
    return out


def _stamp_texts(path: Path) -> list[tuple[int, str]]:
    """``(line, stamp text)`` of every pose line of a TUM file (as :func:`read_tum` reads it)."""
    out = []
    for n, line in enumerate(read_text_utf8(path).splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if fields:
            out.append((n, fields[0]))
    return out


def _is_whole(text: str) -> bool:
    try:
        value = Decimal(text)
    except InvalidOperation:
        return True  # not a number at all: read_tum names it
    return value.is_finite() and value == value.to_integral_value()


def _integer_stamps(path: Path) -> bool:
    """Whether every stamp of the TUM file ``path`` is written as an integer (``17``)."""
    return all(_INTEGER.fullmatch(t) for _, t in _stamp_texts(path))


def _check_units(file: Path, seq: _TruthSequence, where: str) -> None:
    """Refuse estimates whose stamps cannot be in the unit of ``seq``'s (see the module doc)."""
    texts = _stamp_texts(file)
    if seq.stamp_unit == "frame":
        bad = next(((n, t) for n, t in texts if not _is_whole(t)), None)
        if bad is not None:
            raise ValueError(
                f"--estimates {file}: line {bad[0]}: stamp {bad[1]} is not a whole number, but "
                f"the ground truth's stamps ({where}) are frame numbers: the units cannot match "
                "(seconds against frame numbers?); write the estimates with the ground truth's "
                "frame numbers"
            )
        return
    keys = seq.stamps.tolist()
    fraction = next((k for k in keys if k % 1_000_000), None)
    if fraction is not None and texts and all(_INTEGER.fullmatch(t) for _, t in texts):
        shown = ", ".join(t for _, t in texts[:3])
        raise ValueError(
            f"--estimates {file}: every stamp is a whole number ({shown}, ...), but the ground "
            f"truth's ({where}) are seconds with fractions ({format_stamp(fraction, 'us')}): "
            "the units cannot match (frame numbers against seconds?); write the estimates "
            "with the ground truth's timestamps"
        )


def _match(
    truth: list[_TruthSequence], est: _Estimates
) -> tuple[dict[str, tuple[torch.Tensor, torch.Tensor]], int, list[str], dict[str, list[int]]]:
    """Per sequence ``(poses (M, 7) with NaN rows where missing, found (M,) bool)``, the number
    of estimates that match no ground-truth frame, examples of those, and the stamps of the
    estimate file paired with each sequence."""
    paired: dict[str, list[int]] = {}
    out: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
    unmatched: list[str] = []
    used: set[str] = set()
    files_used: set[str] = set()
    for seq in truth:
        m = len(seq.stamps)
        rows = torch.full((m, 7), math.nan, dtype=torch.float64)
        found = torch.zeros(m, dtype=torch.bool)
        if est.named is not None:
            if seq.names is None:
                raise ValueError(
                    "--estimates name their images (a pose list) but the ground truth is keyed "
                    "by timestamps (TUM): give ground truth with image names (a pose list or a scene)"
                )
            for i, names in enumerate(seq.names):
                hit = next((n for n in names if n in est.named), None)
                if hit is not None:
                    rows[i], found[i] = est.named[hit], True
                    used.add(hit)
        else:
            file = est.files.get(seq.name)
            if file is None and len(truth) == 1 and len(est.files) == 1:
                file = next(iter(est.files.values()))
            if file is None:
                out[seq.name] = (rows, found)
                continue
            files_used.add(file.stem)
            _check_units(file, seq, f"sequence {seq.name}")
            stamps, poses = read_tum(file, stamp_unit=seq.stamp_unit)
            paired[seq.name] = stamps.tolist()
            at = {int(k): j for j, k in enumerate(stamps.tolist())}
            x = poses.tensor()
            keys = seq.stamps.tolist()
            for i, k in enumerate(keys):
                if k in at:
                    rows[i], found[i] = x[at.pop(k)], True
            unmatched += [f"{file.name}: stamp {format_stamp(k, seq.stamp_unit)}" for k in at]
        out[seq.name] = (rows, found)
    if est.named is not None:
        unmatched = [n for n in est.named if n not in used]
    else:
        for stem, file in est.files.items():
            if stem not in files_used:
                unmatched += [f"{file.name}: stamp {t}" for _, t in _stamp_texts(file)]
    return out, len(unmatched), unmatched[:5], paired


def _span(keys: list[int], unit: StampUnit) -> str:
    return f"{format_stamp(min(keys), unit)} to {format_stamp(max(keys), unit)}"


def _no_match_hint(
    truth: list[_TruthSequence], est: _Estimates, paired: dict[str, list[int]]
) -> str:
    if est.named is not None:
        gt = truth[0].names[0] if truth[0].names else []
        return f"estimates name frames like {next(iter(est.named))!r}, the ground truth like {gt}"
    if paired:  # the files fit sequences: it is the stamps that differ
        by_name = {s.name: s for s in truth}
        parts = []
        for name, keys in paired.items():
            seq = by_name[name]
            file = est.files.get(name) or next(iter(est.files.values()))
            parts.append(
                f"none of the {len(keys)} stamps of {file.name} ({_span(keys, seq.stamp_unit)}) "
                f"is a stamp of ground-truth sequence {name} "
                f"({_span(seq.stamps.tolist(), seq.stamp_unit)})"
            )
        return "; ".join(parts)
    return (
        f"estimate files {sorted(est.files)} for ground-truth sequences {[s.name for s in truth]}"
    )


def finite_or_null(obj: Any) -> Any:
    """``obj`` (nested dicts and lists) with every infinite or NaN float as None (JSON null)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [finite_or_null(v) for v in obj]
    return obj


def _frame_errors(
    truth: list[_TruthSequence], matched: dict[str, tuple[torch.Tensor, torch.Tensor]]
) -> tuple[dict[str, tuple[torch.Tensor, torch.Tensor]], dict[str, SequenceErrors]]:
    """Per sequence ``(translation, rotation_deg)`` with ``inf`` where a frame has no estimate,
    and the same as the reports draw them (NaN there)."""
    errors: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
    sequences: dict[str, SequenceErrors] = {}
    for seq in truth:
        rows, found = matched[seq.name]
        t = torch.full((len(found),), math.inf, dtype=torch.float64)
        r = t.clone()
        if bool(found.any()):
            t[found], r[found] = frame_errors(
                pp.SE3(rows[found]), pp.SE3(seq.poses.tensor()[found])
            )
        errors[seq.name] = (t, r)
        sequences[seq.name] = SequenceErrors(
            stamps=seq.stamps.numpy(),
            predicted=rows[:, :3].numpy(),
            truth=seq.poses.tensor()[:, :3].numpy(),
            translation_m=torch.where(found, t, math.nan).numpy(),
            rotation_deg=torch.where(found, r, math.nan).numpy(),
        )
    return errors, sequences


def score(
    *,
    estimates: str | os.PathLike,
    out: str | os.PathLike,
    ground_truth: str | os.PathLike | None = None,
    dataset: str | None = None,
    root: str | os.PathLike | None = None,
    scene: str | None = None,
    split: Split = "test",
    format: EstimateFormat = "auto",
    source_frame: bool = False,
    label: str | None = None,
    plots: bool = True,
) -> Scoring:
    """Score ``estimates`` against ``ground_truth`` (a file or folder) or a scene; writes ``out``
    (``metrics.json``, ``report.md``, ``plots/``). See the module doc for the rules."""
    from_scene = (dataset, root, scene) != (None, None, None)
    if from_scene == (ground_truth is not None):
        raise ValueError(
            "give the ground truth as --ground-truth FILE or as --dataset/--root/--scene"
        )
    if split not in ("train", "val", "test"):
        raise ValueError(f"--split: expected 'train', 'val' or 'test', got {split!r}")
    est_path = Path(estimates)
    est = _read_estimates(est_path, format)
    unit = "m"
    record = None
    if ground_truth is None:
        if dataset is None or root is None or scene is None:
            raise ValueError("a ground-truth scene needs --dataset, --root and --scene")
        truth = _truth_from_scene(dataset, Path(root), scene, split)
        unit = translation_unit(Path(root), scene)
        record = read_import_record(Path(root) / scene)
        gt_label = f"{dataset} {root}/{scene} ({split} split)"
        gt_name = scene
    else:
        truth = _truth_from_files(Path(ground_truth))
        gt_label = gt_name = str(ground_truth)
    matched, unmatched, examples, paired = _match(truth, est)
    if not any(bool(found.any()) for _, found in matched.values()):
        raise ValueError(
            f"--estimates {est_path}: no estimate matches a ground-truth frame "
            f"({_no_match_hint(truth, est, paired)})"
        )
    if source_frame:
        if record is None:
            raise ValueError(
                "--source-frame: the ground truth must be a scene that geoloc import wrote"
            )
        s, G = world_change(record)
        for rows, found in matched.values():
            if bool(found.any()):
                rows[found] = to_scene_frame(pp.SE3(rows[found]), s, G).tensor()

    errors, sequences = _frame_errors(truth, matched)

    metrics: dict[str, Any] = summarize(errors)
    missing = {name: int((~found).sum()) for name, (_, found) in matched.items()}
    metrics["missing"] = total_missing = sum(missing.values())
    metrics["estimated"] = sum(len(seq.stamps) for seq in truth) - total_missing
    for name, n in missing.items():
        metrics["sequences"][name]["missing"] = n
    metrics["unmatched_estimates"] = unmatched
    if examples:
        metrics["unmatched_examples"] = examples
    metrics["translation_unit"] = unit
    metrics["run"] = {
        "model": label or est_path.stem,
        "estimates": str(est_path),
        "ground_truth": gt_label,
        "scene": gt_name,
        "source_frame": source_frame,
    }
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out}: exists and is not a folder")
    write_json(out / "metrics.json", finite_or_null(metrics))
    write_evaluation_report(out, metrics, sequences, plots=plots)
    return Scoring(metrics, errors, sequences)
