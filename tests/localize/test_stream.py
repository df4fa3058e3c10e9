"""The stream's semantics, exactly: each mode against an offline pass, causality, failures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pypose as pp
import pytest
import torch

from geoloc import Relocalizer
from geoloc.data.images import read_image
from geoloc.localize.frames import list_images
from geoloc.runtime.predict import ClipPredictions
from tests.localize.test_offline import assert_same_poses


def _frames(sequence_dir: Path) -> list[np.ndarray]:
    return [read_image(p) for p in list_images(sequence_dir)]


def _clip(reloc: Relocalizer, frames: list[np.ndarray]) -> torch.Tensor:
    return reloc.to_input([reloc.prepare(f, i) for i, f in enumerate(frames)])[None]


def _window(frames: list, t: int, n: int, k: int) -> list:
    """The chain's last min(n, ...) frames ending at t; a lone frame is the clip (f, f)."""
    chain = frames[t % k : t + 1 : k][-n:]
    return chain * 2 if len(chain) == 1 else chain


def _stream(reloc: Relocalizer, frames, **options):
    session = reloc.stream(**options)
    return [session.push(f) for f in frames]


@pytest.mark.parametrize("run_name", ["lsg_run", "skip_run"])
def test_window_mode_is_the_clip_that_ends_at_each_frame(run_name, request, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(request.getfixturevalue(run_name))
    frames = _frames(sequence_dir)
    n, k = reloc.steps, reloc.skip
    got = _stream(reloc, frames, mode="window")
    with torch.no_grad():
        for t, frame in enumerate(got):
            clip = _window(frames, t, n, k)
            want = reloc.model(_clip(reloc, clip)).global_poses[0, -1]
            assert_same_poses(frame.pose, reloc.to_world(want))
            assert frame.window == len(_window(frames, t, n, k)) if t >= k else frame.window == 1
            assert frame.partial == (t < (n - 1) * k) and frame.pgo == "off"


def test_carried_mode_basic_is_the_chain_so_far(skip_run, sequence_dir) -> None:
    # Without content augmentation the estimator sees the frame alone: carrying the ConvLSTM
    # state changes nothing but the VO, and the pose is model(chain so far)'s last.
    reloc = Relocalizer.from_checkpoint(skip_run)
    frames = _frames(sequence_dir)
    k = reloc.skip
    got = _stream(reloc, frames, mode="carried")
    with torch.no_grad():
        for t, frame in enumerate(got):
            chain = frames[t % k : t + 1 : k]
            clip = chain * 2 if len(chain) == 1 else chain
            want = reloc.model(_clip(reloc, clip)).global_poses[0, -1]
            assert_same_poses(frame.pose, reloc.to_world(want))


def test_carried_mode_full_attends_to_the_last_states_of_one_pass(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frames = _frames(sequence_dir)
    net, n = reloc.model, reloc.steps
    got = _stream(reloc, frames, mode="carried")
    with torch.no_grad():
        clip = _clip(reloc, frames)[0]
        x = net.encode(clip)
        fused = net.fuse_pair(x[:-1], x[1:])
        outputs, cells = net.convlstm(fused[None])  # one pass over the whole stream
        for t in range(1, len(frames)):
            lo = max(0, t - (n - 1))
            logq, _ = net.global_logq(x[None, t : t + 1], outputs[:, lo:t], cells[:, lo:t])
            want = pp.SE3(_pose(logq[0, 0]))
            assert_same_poses(got[t].pose, reloc.to_world(want))
        # the first frame: the clip (f0, f0)
        first = net(_clip(reloc, frames[:1] * 2)).global_poses[0, -1]
        assert_same_poses(got[0].pose, reloc.to_world(first))


def _pose(logq: torch.Tensor) -> torch.Tensor:
    from geoloc.geometry import logq_to_pose

    return logq_to_pose(logq.float()).tensor().double()


def test_fixed_lag_pgo_over_the_window(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frames = _frames(sequence_dir)
    n = reloc.steps
    got = _stream(reloc, frames, mode="window", pgo=True)
    with torch.no_grad():
        outs = [reloc.model(_clip(reloc, _window(frames, t, n, 1))) for t in range(len(frames))]
    raw = [o.global_poses.tensor()[0, -1].double() for o in outs]
    rel = [o.relative_poses.tensor()[0, -1].double() for o in outs]
    assert got[0].pgo == "skipped: one frame"
    for t in range(1, len(frames)):
        lo = max(0, t - (n - 1))
        clip = ClipPredictions(
            pp.SE3(torch.stack(raw[lo : t + 1])[None]),
            pp.SE3(torch.stack(rel[lo + 1 : t + 1])[None]),
        )
        refined, result = reloc.refine(clip)
        assert_same_poses(got[t].pose, reloc.to_world(refined[0, -1]))
        assert_same_poses(got[t].raw_pose, reloc.to_world(pp.SE3(raw[t])))
        assert got[t].pgo == result.status[0]
    moved = [float(torch.dist(f.pose.tensor(), f.raw_pose.tensor())) for f in got[1:]]
    assert max(moved) > 1e-6  # the VO edges move the poses


@pytest.mark.parametrize("mode", ["carried", "window"])
def test_poses_up_to_t_do_not_depend_on_later_frames(lsg_run, sequence_dir, mode) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frames = _frames(sequence_dir)
    t = 6
    rng = np.random.default_rng(0)
    changed = frames[: t + 1] + [
        rng.integers(0, 256, f.shape, dtype=np.uint8) for f in frames[t + 1 :]
    ]
    a = _stream(reloc, frames, mode=mode, pgo=True)
    b = _stream(reloc, changed, mode=mode, pgo=True)
    for fa, fb in zip(a[: t + 1], b[: t + 1], strict=True):
        assert torch.equal(fa.pose.tensor(), fb.pose.tensor())
    assert not torch.equal(a[t + 1].pose.tensor(), b[t + 1].pose.tensor())


def test_a_failed_frame_is_reported_and_left_out(lsg_run, sequence_dir, tmp_path) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    paths = list_images(sequence_dir)
    broken = tmp_path / paths[4].name
    broken.write_bytes(paths[4].read_bytes()[:100])
    session = reloc.stream()
    got = [session.push(p, int(i) * 10) for i, p in enumerate([*paths[:4], broken, *paths[5:]])]
    assert got[4].pose is None and not got[4].ok and got[4].stamp == 40
    assert "truncated PNG" in got[4].error and str(broken) in got[4].error
    assert session.frames == len(paths) and session.localized == len(paths) - 1
    without = _stream(reloc, [*paths[:4], *paths[5:]])
    for a, b in zip([f for f in got if f.ok], without, strict=True):
        assert torch.equal(a.pose.tensor(), b.pose.tensor())
    odd = session.push(np.zeros((96, 64, 3), np.uint8), 140)
    assert odd.pose is None and "64x96 pixels" in odd.error and "trained on 64x48" in odd.error
    with pytest.raises(ValueError, match="stamp 3 after"):
        session.push(paths[0], 3)


def test_baselines_stream_frame_by_frame(posenet_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(posenet_run)
    frames = _frames(sequence_dir)
    got = _stream(reloc, frames)
    offline = reloc.localize(frames)
    assert_same_poses(pp.SE3(torch.stack([f.pose.tensor() for f in got])), offline.poses)
    assert {(f.window, f.partial, f.pgo) for f in got} == {(1, False, "off")}
    with pytest.raises(ValueError, match="fixed-lag PGO needs them"):
        reloc.stream(pgo=True)
    with pytest.raises(ValueError, match="mode: expected one of carried, window"):
        reloc.stream(mode="sliding")


def test_memory_is_bounded(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frame = _frames(sequence_dir)[0]
    for mode in ("carried", "window"):
        session = reloc.stream(mode=mode)
        for _ in range(3 * reloc.steps):
            session.push(frame)
        kept = session._past  # the only per-frame storage of a session
        assert len(kept) == kept.maxlen == (reloc.steps - 1) * reloc.skip
