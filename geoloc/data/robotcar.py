"""Oxford RobotCar on disk: the raw files, the splits, and the prepared (cached) frames.

Raw layout, per traverse folder ``<root>/<date>/`` (``date`` like ``2014-06-26-08-53-56``):

- ``stereo.timestamps``: one line per stereo frame, ``<timestamp> <chunk>``; timestamps are
  UNIX microseconds, the chunk is the download archive the frame ships in.
- ``stereo/centre/<timestamp>.png``: the raw centre image, an 8-bit Bayer mosaic, pattern
  GBRG (see :mod:`geoloc.data.bayer`).
- ``gps/ins.csv``: a header line, then ``timestamp, ins_status, latitude, longitude,
  altitude, northing, easting, down, utm_zone, velocity_north, velocity_east,
  velocity_down, roll, pitch, yaw``. Only ``INS_SOLUTION_GOOD`` rows are used. The pose of
  a row is translation ``(northing, easting, down)`` (absolute UTM, metres) and rotation
  ``Rz(yaw) Ry(pitch) Rx(roll)`` (:mod:`geoloc.geometry.euler`): the INS (vehicle) frame,
  x forward, y right, z down, as MapNet uses it; no camera extrinsics are applied.
- ``vo/vo.csv``: relative stereo visual odometry (not used by geoloc).

``geoloc prepare robotcar`` (:mod:`geoloc.data.robotcar_prepare`) writes
``<date>/geoloc/centre_<size>/<timestamp>.png`` (demosaiced, shorter side ``size``),
``<date>/geoloc/poses.txt`` (TUM format: seconds, UTM translation, quaternion xyzw: the
INS interpolated at each image timestamp) and ``<date>/geoloc/report.json``. This loader
reads only that prepared output. Translations are normalized with the training split's
mean and spread (:mod:`geoloc.data.scene`); ``stamps`` are microseconds.

Scenes (MapNet's splits, and the paper's extra FULL tests): ``loop`` (test LOOP1 and LOOP2),
``loop1``, ``loop2``, ``full`` (test FULL1 and FULL2), ``full1`` ... ``full8``; sequence names
are the dates. ``train_dates`` / ``test_dates`` options define any other split (plain folder
names, no date in both).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import torch

from geoloc.data.errors import DatasetError, read_text
from geoloc.data.scene import Scene, Split
from geoloc.data.sequence import Sequence
from geoloc.data.tum import read_tum_poses
from geoloc.io import plain_name

__all__ = [
    "INS_COLUMNS",
    "ROBOTCAR_SPLITS",
    "RobotCar",
    "prepared_dir",
    "read_ins",
    "read_stereo_timestamps",
]

LOOP_TRAIN = ["2014-06-26-08-53-56", "2014-06-26-09-24-58"]
FULL_TRAIN = ["2014-11-28-12-07-13", "2014-12-02-15-30-08"]
LOOP_TESTS = {"loop1": "2014-06-23-15-41-25", "loop2": "2014-06-23-15-36-04"}
FULL_TESTS = {
    "full1": "2014-12-09-13-21-02",
    "full2": "2014-12-12-10-45-15",
    "full3": "2014-12-05-11-09-10",
    "full4": "2014-11-25-09-18-32",
    "full5": "2015-02-03-08-45-10",
    "full6": "2015-02-24-12-32-19",
    "full7": "2014-12-10-18-10-50",
    "full8": "2014-12-17-18-18-43",
}
ROBOTCAR_SPLITS: dict[str, tuple[list[str], list[str]]] = {
    "loop": (LOOP_TRAIN, [LOOP_TESTS["loop1"], LOOP_TESTS["loop2"]]),
    "full": (FULL_TRAIN, [FULL_TESTS["full1"], FULL_TESTS["full2"]]),
    **{k: (LOOP_TRAIN, [v]) for k, v in LOOP_TESTS.items()},
    **{k: (FULL_TRAIN, [v]) for k, v in FULL_TESTS.items()},
}
"""Scene name to ``(train dates, test dates)``."""

INS_COLUMNS = (
    "timestamp",
    "ins_status",
    "latitude",
    "longitude",
    "altitude",
    "northing",
    "easting",
    "down",
    "utm_zone",
    "velocity_north",
    "velocity_east",
    "velocity_down",
    "roll",
    "pitch",
    "yaw",
)
INS_GOOD = "INS_SOLUTION_GOOD"


def prepared_dir(root: Path, date: str) -> Path:
    """Where ``geoloc prepare robotcar`` writes a traverse's cache."""
    return root / date / "geoloc"


def read_stereo_timestamps(path: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """``(timestamps int64 (M,), chunks int64 (M,))`` from ``stereo.timestamps``."""
    if not path.is_file():
        raise DatasetError(path, "timestamp file is missing")
    stamps: list[int] = []
    chunks: list[int] = []
    seen: dict[int, int] = {}
    for lineno, line in enumerate(read_text(path, "timestamp file").splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 2:
            raise DatasetError(path, f"line {lineno}: expected '<timestamp> <chunk>', got {line!r}")
        try:
            stamp, chunk = int(parts[0]), int(parts[1])
        except ValueError:
            raise DatasetError(path, f"line {lineno}: not integers: {line!r}") from None
        if stamp in seen:
            raise DatasetError(
                path, f"line {lineno}: duplicate timestamp {stamp} (also on line {seen[stamp]})"
            )
        seen[stamp] = lineno
        stamps.append(stamp)
        chunks.append(chunk)
    if not stamps:
        raise DatasetError(path, "timestamp file lists no frames")
    return torch.tensor(stamps, dtype=torch.int64), torch.tensor(chunks, dtype=torch.int64)


def read_ins(path: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """``(stamps int64 (K,), northing-easting-down (K, 3), roll-pitch-yaw (K, 3), dropped)``.

    Keeps the ``INS_SOLUTION_GOOD`` rows (``dropped`` counts the others), in file order,
    which must be strictly increasing in time. Values are float64.
    """
    if not path.is_file():
        raise DatasetError(path, "INS file is missing")
    with io.StringIO(read_text(path, "INS file"), newline="") as f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader, [])]
        missing = [c for c in INS_COLUMNS if c not in header]
        if missing:
            raise DatasetError(path, f"header lacks column(s) {missing}; got {header}")
        col = {c: header.index(c) for c in INS_COLUMNS}
        stamps: list[int] = []
        rows: list[list[float]] = []
        dropped = 0
        for lineno, row in enumerate(reader, 2):
            if not row:
                continue
            if len(row) != len(header):
                raise DatasetError(
                    path, f"line {lineno}: {len(row)} fields, header has {len(header)}"
                )
            if row[col["ins_status"]].strip() != INS_GOOD:
                dropped += 1
                continue
            try:
                stamp = int(row[col["timestamp"]])
                values = [
                    float(row[col[c]])
                    for c in ("northing", "easting", "down", "roll", "pitch", "yaw")
                ]
            except ValueError as err:
                raise DatasetError(path, f"line {lineno}: not a number: {err}") from None
            if stamps and stamp <= stamps[-1]:
                what = (
                    "duplicate timestamp" if stamp == stamps[-1] else "timestamp goes back in time"
                )
                raise DatasetError(path, f"line {lineno}: {what} ({stamp})")
            stamps.append(stamp)
            rows.append(values)
    if len(stamps) < 2:
        raise DatasetError(
            path, f"fewer than 2 {INS_GOOD} rows ({len(stamps)}); cannot interpolate"
        )
    values_t = torch.tensor(rows, dtype=torch.float64)
    bad = ~torch.isfinite(values_t).all(dim=1)
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0])
        raise DatasetError(path, f"INS row at time {stamps[i]} has NaN or infinite values")
    return torch.tensor(stamps, dtype=torch.int64), values_t[:, :3], values_t[:, 3:], dropped


def _check_dates(dates: dict[str, list[str]]) -> None:
    """``ValueError`` for a date that is not a plain folder name, or one in both splits."""
    for split, names in dates.items():
        for name in names:
            try:
                plain_name(name)
            except ValueError as err:
                raise ValueError(f"{split}_dates: {err}") from None
    for date in dates["test"]:
        if date in dates["train"]:
            raise ValueError(
                f"{date} is in both train_dates and test_dates: a test traverse must never be "
                "trained on"
            )


class RobotCar(Scene):
    """``open_scene("robotcar", root, "loop")`` over frames prepared by ``geoloc prepare robotcar``."""

    dataset = "robotcar"

    def __init__(
        self,
        root: str | Path,
        name: str,
        *,
        size: int = 256,
        train_dates: list[str] | None = None,
        test_dates: list[str] | None = None,
        normalize_translation: bool = True,
        **options,
    ) -> None:
        super().__init__(root, name, normalize_translation=normalize_translation, **options)
        if (train_dates is None) != (test_dates is None):
            raise ValueError("train_dates and test_dates: give both or neither")
        if train_dates is not None and test_dates is not None:
            self.dates = {"train": list(train_dates), "test": list(test_dates)}
            _check_dates(self.dates)
        elif name.lower() in ROBOTCAR_SPLITS:
            train, test = ROBOTCAR_SPLITS[name.lower()]
            self.dates = {"train": train, "test": test}
        else:
            raise ValueError(
                f"scene: expected one of {', '.join(ROBOTCAR_SPLITS)} (or train_dates/test_dates), "
                f"got {name!r}"
            )
        self.size = size

    def default_cache_dir(self) -> Path:
        return self.root / ".geoloc_cache" / self.name.lower()

    def _read_split(self, split: Split) -> list[Sequence]:
        return [self._read_date(date) for date in self.dates[split]]

    def _read_date(self, date: str) -> Sequence:
        folder = self.root / date
        if not folder.is_dir():
            raise DatasetError(folder, "traverse folder does not exist")
        cache = prepared_dir(self.root, date)
        pose_file = cache / "poses.txt"
        image_dir = cache / f"centre_{self.size}"
        if not pose_file.is_file() or not image_dir.is_dir():
            raise DatasetError(
                cache,
                f"traverse not prepared at size {self.size}: run "
                f"'geoloc prepare robotcar --root {self.root} --date {date} --size {self.size}'",
            )
        stamps, poses = read_tum_poses(pose_file)
        stamps_us = stamps.tolist()
        images = {
            int(p.stem): p for p in image_dir.iterdir() if p.suffix == ".png" and p.stem.isdigit()
        }
        missing = [s for s in stamps_us if s not in images]
        if missing:
            raise DatasetError(
                pose_file,
                f"pose without an image: {image_dir.name}/{missing[0]}.png is missing "
                f"({len(missing)} such pose(s)); rerun 'geoloc prepare robotcar'",
            )
        extra = sorted(set(images) - set(stamps_us))
        if extra:
            raise DatasetError(
                images[extra[0]],
                f"image without a pose in {pose_file} ({len(extra)} such image(s))",
            )
        return Sequence(date, [images[s] for s in stamps_us], poses, stamps, pose_file, "us")
