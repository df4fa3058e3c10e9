"""The depth warp against the truth: the synthetic renderer draws the view at ``P Delta``.

A frame rendered at ``P`` and warped with its depth to ``P Delta`` must show what the renderer
draws at ``P Delta`` on the pixels the warp calls valid. Thresholds, for offsets up to 10 cm
and 5 degrees at 160x120 (measured on these six frames: 1.4 to 4.4 grey levels, 2.7 on
average; relative depth errors 0.03 % mean, at worst 1.2 % at the 99th percentile; the same
frames warped the wrong way round differ by 11 to 32 grey levels): per frame a mean absolute difference below 8 grey levels
(of 255), below 4 on average over the frames; a mean relative depth error below 0.2 % and a
99th percentile below 2 %; at least 70 % of the pixels valid. The large differences left are
single pixels at colour edges, where a bilinear lookup mixes two texels that the renderer
keeps apart.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geoloc.data.synth import Renderer, SynthConfig, build_scene, camera_path, intrinsics_matrix
from geoloc.geometry import compose, invert, pose_to_matrix, random_offsets, warp_to_offset

SIZE = (160, 120)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(build_scene(SynthConfig(seed=0)), SIZE, intrinsics_matrix(SIZE))


def _render(renderer: Renderer, P) -> tuple[np.ndarray, np.ndarray]:
    T = pose_to_matrix(P).numpy()
    frame = renderer.render(T[:3, :3], T[:3, 3])
    return frame.bgr.astype(np.float32), frame.depth


def _compare(renderer: Renderer, P, D) -> tuple[float, float, float, float]:
    """``(valid fraction, mean abs colour difference, mean and p99 relative depth error)``."""
    image, depth = _render(renderer, P)
    truth, true_depth = _render(renderer, compose(P, D))
    view = warp_to_offset(
        torch.from_numpy(image).permute(2, 0, 1)[None],
        torch.from_numpy(depth)[None],
        torch.from_numpy(intrinsics_matrix(SIZE)),
        D,
    )
    valid = view.valid[0].numpy()
    colour = np.abs(view.image[0].permute(1, 2, 0).numpy() - truth)[valid]
    rel = np.abs(view.depth[0].numpy() - true_depth)[valid] / true_depth[valid]
    return (
        float(valid.mean()),
        float(colour.mean()),
        float(rel.mean()),
        float(np.quantile(rel, 0.99)),
    )


def _cases() -> list[tuple[int, object]]:
    path = camera_path(SynthConfig(seed=0), 1)
    offsets = random_offsets(6, 0.1, 5.0, generator=torch.Generator().manual_seed(3))
    frames = np.linspace(0, len(path) - 1, 6).astype(int)
    return [(int(i), (path[i], offsets[k])) for k, i in enumerate(frames)]


def test_a_warped_frame_matches_the_view_rendered_at_the_offset_pose(renderer):
    diffs = []
    for _, (P, D) in _cases():
        valid, colour, rel_mean, rel_p99 = _compare(renderer, P, D)
        assert valid >= 0.7
        assert colour < 8.0
        assert rel_mean < 2e-3 and rel_p99 < 2e-2
        diffs.append(colour)
    assert float(np.mean(diffs)) < 4.0


def test_the_threshold_tells_a_wrong_offset_apart(renderer):
    # The same comparison with the offset applied the wrong way round (P Delta^-1 warped as
    # P Delta) fails it: the thresholds are not loose enough to pass anything.
    diffs = []
    for _, (P, D) in _cases():
        image, depth = _render(renderer, P)
        truth, _ = _render(renderer, compose(P, invert(D)))
        view = warp_to_offset(
            torch.from_numpy(image).permute(2, 0, 1)[None],
            torch.from_numpy(depth)[None],
            torch.from_numpy(intrinsics_matrix(SIZE)),
            D,
        )
        valid = view.valid[0].numpy()
        diffs.append(np.abs(view.image[0].permute(1, 2, 0).numpy() - truth)[valid].mean())
    assert float(np.mean(diffs)) > 4.0
