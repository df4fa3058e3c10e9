"""The paper's hard cases in the synthetic room: present, switchable, of the strength asked.

Look-alike places: the two alcoves render the same image from corresponding spots (4 m
apart) while the frames before each visit differ; texture-less: the near wall is one flat
colour; repetitive: the brick wall looks the same a whole number of bricks further on.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from geoloc.data.synth import (
    Renderer,
    SynthConfig,
    build_scene,
    intrinsics_matrix,
    synthesize_scene,
)
from geoloc.data.synth.paths import ALCOVE_VIEW_LOCAL, look_angles, pose_from_angles
from geoloc.data.synth.scene import alcove_point
from geoloc.geometry import pose_to_matrix

SIZE = (80, 60)


@cache
def _renderer(**options) -> Renderer:
    config = SynthConfig(size=SIZE, texel_m=0.04, **options)
    return Renderer(build_scene(config), SIZE, intrinsics_matrix(SIZE))


def _render(position, yaw: float, pitch: float = 0.0, **options):
    """Colour (float) and group fractions of a view; angles in radians."""
    pose = pose_from_angles(
        torch.tensor(np.asarray([position], dtype=np.float64)),
        torch.tensor([yaw], dtype=torch.float64),
        torch.tensor([pitch], dtype=torch.float64),
        torch.zeros(1, dtype=torch.float64),
    )
    T = pose_to_matrix(pose)[0].numpy()
    frame = _renderer(**options).render(T[:3, :3], T[:3, 3])
    return frame.bgr.astype(np.float64), frame.group_fractions


def _alcove_view(name: str, offset=(0.0, 0.0, 0.0), dyaw: float = 0.0, **options):
    spot = alcove_point(name, ALCOVE_VIEW_LOCAL + np.asarray(offset))
    yaw, pitch = look_angles(spot, alcove_point(name, np.array([0.0, 1.2, 0.0])))
    return _render(spot, yaw + dyaw, pitch, **options)


@pytest.mark.parametrize(
    ("offset", "dyaw"),
    [((0.0, 0.0, 0.0), 0.0), ((0.05, -0.04, 0.06), 0.04), ((-0.06, 0.03, 0.0), -0.05)],
)
def test_lookalike_places_render_alike(offset, dyaw) -> None:
    a, frac_a = _alcove_view("A", offset, dyaw)
    b, frac_b = _alcove_view("B", offset, dyaw)
    assert frac_a["alcove-A"] > 0.95 and frac_b["alcove-B"] > 0.95
    assert np.abs(a - b).mean() < 0.5  # of 255
    assert np.mean(np.all(a == b, axis=-1)) > 0.98
    # ... from camera positions 4 m apart
    assert (
        np.linalg.norm(alcove_point("B", ALCOVE_VIEW_LOCAL) - alcove_point("A", ALCOVE_VIEW_LOCAL))
        == 4.0
    )


def test_lookalike_strength_and_switch() -> None:
    diffs = []
    for strength in (0.0, 0.5, 1.0):
        a, _ = _alcove_view("A", lookalike_strength=strength)
        b, _ = _alcove_view("B", lookalike_strength=strength)
        diffs.append(np.abs(a - b).mean())
    assert diffs[0] > 20 and diffs[0] > diffs[1] > diffs[2]
    off_a, _ = _alcove_view("A", lookalike=False)
    off_b, _ = _alcove_view("B", lookalike=False)
    strength0_b, _ = _alcove_view("B", lookalike_strength=0.0)
    np.testing.assert_array_equal(off_b, strength0_b)
    # instance A never changes: only B is blended towards it
    np.testing.assert_array_equal(off_a, _alcove_view("A")[0])


def test_sequence_disambiguates_lookalike_visits(tmp_path: Path) -> None:
    root = synthesize_scene(
        tmp_path,
        size=(32, 24),
        train_seqs=3,
        train_walks=1,
        test_seqs=0,
        val_seqs=0,
        texel_m=0.05,
    )
    meta = json.loads((root / "scene.json").read_text())["lookalike"]
    assert meta["sequences_passing"] == ["seq-01", "seq-02", "seq-03"]
    share = {
        seq: sum(last - first + 1 for spans in runs.values() for first, last in spans) / 400
        for seq, runs in meta["views"].items()
    }
    # a tour glances into each alcove once a round; the walk (seq-03) again and again
    assert max(share["seq-01"], share["seq-02"]) < 0.1
    assert share["seq-03"] > 0.15
    glances: dict[str, list[tuple[str, int]]] = {"A": [], "B": []}
    for seq, runs in meta["views"].items():
        for name, spans in runs.items():
            lengths = [last - first + 1 for first, last in spans]
            # each tour glances into each alcove (dwell 3 + turning in and out) ...
            if seq != "seq-03":
                assert max(lengths, default=0) >= 6, f"{seq} should look into alcove {name}"
            # ... briefly: a clip a little longer than the glance always sees its lead-in
            assert max(lengths, default=0) <= 16
            glances[name] += [(seq, i) for first, last in spans for i in range(first, last + 1)]

    def image(seq: str, i: int) -> np.ndarray:
        return cv2.imread(str(root / seq / f"frame-{i:06d}.color.png")).astype(np.float64)

    lead = 8
    frames = {k: [(s, i) for s, i in v if i >= lead] for k, v in glances.items()}
    difference, a, b = min(
        (float(np.abs(image(*a) - image(*b)).mean()), a, b)
        for a in frames["A"]
        for b in frames["B"]
    )
    # one frame from each alcove looks (nearly) the same: a single image cannot tell them apart
    assert difference < 6, f"the most alike glances {a} and {b} differ by {difference:.1f}"
    # ... and the frames a clip reaches back to from those two differ clearly
    earlier = float(np.abs(image(a[0], a[1] - lead) - image(b[0], b[1] - lead)).mean())
    assert earlier > 4 * difference and earlier > 20


def _std(image: np.ndarray) -> float:
    return float(image.reshape(-1, 3).std(axis=0).max())


def test_textureless_wall() -> None:
    view = ((5.9, 1.5, 1.6), math.pi)  # facing the near wall (z = 0) and its poster
    flat, frac = _render(*view)
    assert frac["room"] == 1.0
    assert _std(flat) == 0.0  # one colour: the wall is flat and evenly lit
    stds = [_std(_render(*view, textureless_strength=s)[0]) for s in (0.0, 0.5)]
    assert stds[0] > 20 and stds[0] > stds[1] > 0
    np.testing.assert_array_equal(
        _render(*view, textureless=False)[0], _render(*view, textureless_strength=0.0)[0]
    )


def test_repetitive_bricks() -> None:
    def wall(z: float, **options):
        image, frac = _render((1.3, 1.4, z), -math.pi / 2, **options)
        assert frac["room"] == 1.0
        return image

    # four bricks (1 m) further along the wall
    assert np.abs(wall(2.0) - wall(3.0)).mean() < 0.5
    assert (
        np.abs(wall(2.0, repetitive_strength=0.0) - wall(3.0, repetitive_strength=0.0)).mean() > 10
    )
    np.testing.assert_array_equal(wall(2.0, repetitive=False), wall(2.0, repetitive_strength=0.0))


def test_hard_case_options_leave_other_surfaces_alone() -> None:
    reference, _ = _alcove_view("A")
    for options in ({"textureless": False}, {"repetitive_strength": 0.3}):
        np.testing.assert_array_equal(_alcove_view("A", **options)[0], reference)
