"""Tiny on-disk datasets in each supported format, with the real files' quirks.

Every writer returns the ground-truth camera-to-world poses it wrote (float64 ``(M, 7)``
``[t, qx qy qz qw]`` arrays per sequence) so tests can check what the loaders read back.
Images are small smooth random colour fields (PNG), different for every frame.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation


def smooth_image(rng: np.random.Generator, size: tuple[int, int], noise: float = 0.0) -> np.ndarray:
    """A ``uint8 (H, W, 3)`` RGB image: bilinear upsampling of a 4x4 random colour grid,
    plus Gaussian pixel noise of std ``noise`` (so PNGs compress like camera images)."""
    w, h = size
    grid = rng.integers(0, 256, size=(4, 4, 3)).astype(np.float32)
    image = cv2.resize(grid, (w, h), interpolation=cv2.INTER_LINEAR)
    if noise:
        image = image + rng.normal(scale=noise, size=image.shape).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)


def write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    bgr = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    assert cv2.imwrite(str(path), bgr)


def trajectory(n: int, seed: int, step: float = 0.05, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``(n, 7)`` camera-to-world poses drifting smoothly (about ``step`` m and 2 deg per frame)."""
    rng = np.random.default_rng(seed)
    t = np.asarray(origin) + np.cumsum(rng.normal(scale=step, size=(n, 3)), axis=0)
    rotvec = np.cumsum(rng.normal(scale=np.deg2rad(2.0), size=(n, 3)), axis=0)
    q = Rotation.from_rotvec(rotvec).as_quat()  # x, y, z, w
    return np.concatenate([t, q], axis=1)


def _seven_scenes_number(v: float) -> str:
    # 7-Scenes writes C printf %e with three-digit exponents on Windows: 9.8890668e-001.
    mantissa, exponent = f"{v:.7e}".split("e")
    return f"{mantissa}e{int(exponent):+04d}"


def write_7scenes(
    root: Path,
    scene: str,
    sequences: dict[str, int],
    train: list[int],
    test: list[int],
    size: tuple[int, int] = (32, 24),
    seed: int = 0,
    noise: float = 0.0,
) -> dict[str, np.ndarray]:
    """``root/scene/seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}`` plus split files.

    ``sequences`` maps folder names (``"seq-01"``) to frame counts; ``train`` / ``test`` are
    sequence numbers written as ``sequenceN`` lines; ``noise`` is the images' pixel noise std.
    """
    scene_dir = Path(root) / scene
    scene_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    truth = {}
    for k, (name, n) in enumerate(sequences.items()):
        folder = scene_dir / name
        folder.mkdir(parents=True, exist_ok=True)
        poses = trajectory(n, seed + 17 * k + 1)
        for i in range(n):
            stem = folder / f"frame-{i:06d}"
            write_png(Path(f"{stem}.color.png"), smooth_image(rng, size, noise))
            depth = rng.integers(500, 4000, size=(size[1], size[0])).astype(np.uint16)
            depth[0, 0] = 65535  # invalid depth marker
            assert cv2.imwrite(f"{stem}.depth.png", depth)
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(poses[i, 3:]).as_matrix()
            T[:3, 3] = poses[i, :3]
            lines = ["".join(_seven_scenes_number(v) + "\t" for v in row) for row in T]
            Path(f"{stem}.pose.txt").write_text("\n".join(lines) + "\n")
        truth[name] = poses
    (scene_dir / "TrainSplit.txt").write_text("".join(f"sequence{n}\n" for n in train))
    (scene_dir / "TestSplit.txt").write_text("".join(f"sequence{n}\n" for n in test))
    return truth


def write_cambridge(
    root: Path,
    scene: str,
    train: dict[str, int],
    test: dict[str, int],
    size: tuple[int, int] = (32, 24),
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """``dataset_train.txt`` / ``dataset_test.txt`` (three header lines) and ``seqN/frameXXXXX.png``.

    Lines hold the camera centre and the NVM world-to-camera rotation as a w-first quaternion.
    """
    scene_dir = Path(root) / scene
    rng = np.random.default_rng(seed)
    truth = {}
    for split, seqs in (("train", train), ("test", test)):
        lines = [
            "Visual Landmark Dataset V1",
            "ImageFile, Camera Position [X Y Z W P Q R]",
            "",
        ]
        for k, (name, n) in enumerate(seqs.items()):
            poses = trajectory(n, seed + 31 * k + (7 if split == "test" else 3), step=0.5)
            poses[:, :3] += [10.0, -20.0, 3.0]
            for i in range(n):
                rel = f"{name}/frame{i + 1:05d}.png"
                write_png(scene_dir / rel, smooth_image(rng, size))
                c2w = Rotation.from_quat(poses[i, 3:])
                x, y, z, w = c2w.inv().as_quat()  # world-to-camera, written w first
                c = poses[i, :3]
                lines.append(
                    f"{rel} {c[0]:.6f} {c[1]:.6f} {c[2]:.6f} {w:.9f} {x:.9f} {y:.9f} {z:.9f}"
                )
            truth[name] = poses
        (scene_dir / f"dataset_{split}.txt").write_text("\n".join(lines) + "\n")
    return truth


def write_tum(
    root: Path,
    scene: str,
    sequences: dict[str, int],
    train: list[str],
    test: list[str],
    size: tuple[int, int] = (32, 24),
    seed: int = 0,
    t0: float = 1305031102.175304,
) -> dict[str, np.ndarray]:
    """``scene/<seq>/poses.txt`` (``timestamp tx ty tz qx qy qz qw``) and ``<seq>/<timestamp>.png``."""
    scene_dir = Path(root) / scene
    rng = np.random.default_rng(seed)
    truth = {}
    for k, (name, n) in enumerate(sequences.items()):
        poses = trajectory(n, seed + 13 * k + 5)
        lines = ["# timestamp tx ty tz qx qy qz qw"]
        base_us = round(t0 * 1e6) + k * 1000 * 1_000_000
        for i in range(n):
            us = base_us + i * 33_333
            stamp = f"{us // 1_000_000}.{us % 1_000_000:06d}"
            write_png(scene_dir / name / f"{stamp}.png", smooth_image(rng, size))
            lines.append(stamp + " " + " ".join(f"{v:.9f}" for v in poses[i]))
        (scene_dir / name / "poses.txt").write_text("\n".join(lines) + "\n")
        truth[name] = poses
    (scene_dir / "train.txt").write_text("".join(f"{s}\n" for s in train))
    (scene_dir / "test.txt").write_text("".join(f"{s}\n" for s in test))
    return truth


def mosaic_gbrg(rgb: np.ndarray) -> np.ndarray:
    """Sample an RGB image with a GBRG Bayer pattern (rows G B G B ... / R G R G ...)."""
    raw = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    raw[0::2, 0::2] = rgb[0::2, 0::2, 1]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 2]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 0]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 1]
    return raw


INS_HEADER = (
    "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
    "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
)


def write_robotcar(
    root: Path,
    date: str,
    n_frames: int,
    size: tuple[int, int] = (64, 48),
    seed: int = 0,
    t0: int = 1_403_774_000_000_000,
    frame_us: int = 62_500,
    ins_us: int = 20_000,
    ins_start_us: int = 0,
    bad_rows: tuple[int, ...] = (3,),
    origin: tuple[float, float, float] = (5_735_000.0, 620_000.0, -110.0),
) -> dict[str, object]:
    """A traverse folder: ``stereo.timestamps``, GBRG mosaics in ``stereo/centre``,
    ``gps/ins.csv`` (50 Hz, the rows in ``bad_rows`` with a not-good status and garbage
    values) and a ``vo/vo.csv`` header. The INS starts ``ins_start_us`` after the first image.

    Returns ``{"stamps": image timestamps, "ins": (stamps, ned, rpy) of the good rows,
    "images": {timestamp: RGB image before mosaicking}}``.
    """
    folder = Path(root) / date
    rng = np.random.default_rng(seed)
    stamps = [t0 + i * frame_us for i in range(n_frames)]
    lines = [f"{s} {1 + i // max(1, n_frames // 2)}" for i, s in enumerate(stamps)]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "stereo.timestamps").write_text("\n".join(lines) + "\n")
    images = {}
    for s in stamps:
        rgb = smooth_image(rng, size)
        images[s] = rgb
        write_png(folder / "stereo" / "centre" / f"{s}.png", mosaic_gbrg(rgb))
    n_ins = (stamps[-1] - t0 - ins_start_us) // ins_us + 3
    ins_t = np.array([t0 + ins_start_us + i * ins_us for i in range(n_ins)], dtype=np.int64)
    speed = 10.0  # m/s heading north-east, slowly turning
    yaw = 0.3 + 0.2 * (ins_t - t0) / 1e6
    ned = np.stack(
        [
            origin[0] + speed * np.cos(0.3) * (ins_t - t0) / 1e6,
            origin[1] + speed * np.sin(0.3) * (ins_t - t0) / 1e6,
            np.full(n_ins, origin[2]),
        ],
        axis=1,
    )
    rpy = np.stack([np.full(n_ins, 0.01), np.full(n_ins, -0.02), yaw], axis=1)
    rows = [INS_HEADER]
    good = np.ones(n_ins, dtype=bool)
    for i in range(n_ins):
        status = "INS_SOLUTION_GOOD"
        n, e, d = ned[i]
        r, p, y = rpy[i]
        if i in bad_rows:
            status, good[i] = "INS_ALIGNMENT_COMPLETE", False
            n, e, d, r, p, y = 0.0, 0.0, 0.0, 3.0, 3.0, 3.0
        rows.append(
            f"{ins_t[i]},{status},51.76,-1.26,110.0,{n:.6f},{e:.6f},{d:.6f},30U,"
            f"1.0,1.0,0.0,{r:.9f},{p:.9f},{y:.9f}"
        )
    (folder / "gps").mkdir(exist_ok=True)
    (folder / "gps" / "ins.csv").write_text("\n".join(rows) + "\n")
    (folder / "vo").mkdir(exist_ok=True)
    (folder / "vo" / "vo.csv").write_text(
        "source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw\n"
    )
    return {"stamps": stamps, "ins": (ins_t[good], ned[good], rpy[good]), "images": images}
