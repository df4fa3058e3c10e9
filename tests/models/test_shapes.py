import pypose as pp
import pytest
import torch

from geoloc.geometry import logq_to_pose
from geoloc.models import MapNet, PoseNet, SeqRelocNet, build_model
from tests.models.conftest import TINY, make_clip


@pytest.mark.parametrize(
    ("content_augmentation", "B", "N", "H", "W"),
    [(False, 1, 2, 64, 64), (True, 2, 3, 64, 96), (True, 1, 5, 96, 64)],
)
def test_lsg_shapes(content_augmentation, B, N, H, W):
    model = build_model("lsg", content_augmentation=content_augmentation, **TINY)
    out = model(make_clip(B, N, H, W))
    assert isinstance(out.global_poses, pp.LieTensor) and out.global_poses.ltype == pp.SE3_type
    assert out.global_poses.shape == (B, N, 7)
    assert out.global_logq.shape == (B, N, 6)
    assert out.relative_poses.shape == (B, N - 1, 7)
    assert out.relative_logq.shape == (B, N - 1, 6)
    assert out.attention is None


@pytest.mark.parametrize("name", ["posenet", "mapnet"])
@pytest.mark.parametrize(("B", "N", "H", "W"), [(1, 1, 64, 64), (2, 4, 64, 96)])
def test_baseline_shapes(name, B, N, H, W):
    model = build_model(name, **TINY)
    assert isinstance(model, PoseNet)
    assert isinstance(model, MapNet) == (name == "mapnet")
    out = model(make_clip(B, N, H, W))
    assert out.global_poses.shape == (B, N, 7)
    assert out.global_logq.shape == (B, N, 6)
    assert out.relative_poses is None and out.relative_logq is None and out.attention is None


def test_poses_come_from_logq(tiny_lsg):
    out = tiny_lsg(make_clip())
    torch.testing.assert_close(out.global_poses.tensor(), logq_to_pose(out.global_logq).tensor())
    torch.testing.assert_close(
        out.relative_poses.tensor(), logq_to_pose(out.relative_logq).tensor()
    )


def test_attention_shapes(tiny_lsg):
    B, N = 2, 4
    out = tiny_lsg(make_clip(B, N, 64, 96), return_attention=True)
    assert out.attention.temporal.shape == (B, N, N - 1)
    assert out.attention.spatial.shape == (B, N, N - 1, tiny_lsg.trunk.out_channels)


@pytest.mark.parametrize(("fusion", "memory"), [("concat", "cell"), ("residual", "hidden")])
def test_switches_build_and_run(fusion, memory):
    model = SeqRelocNet(fusion=fusion, memory=memory, **TINY)
    out = model(make_clip(1, 3))
    assert out.global_logq.shape == (1, 3, 6)
    expected_in = 2 * model.trunk.out_channels if fusion == "concat" else model.trunk.out_channels
    assert model.estimator[0].in_channels == expected_in


def test_narrow_trunk_channels():
    assert build_model("lsg", width=0.25, weights="random").trunk.out_channels == 128
    assert build_model("posenet", width=0.125, weights="random").trunk.out_channels == 64


def test_switches_change_outputs():
    # each switch must reach the computation: same weights, different output
    torch.manual_seed(0)
    base = SeqRelocNet(**TINY).eval()
    clip = make_clip(1, 3)
    ref = base(clip).global_logq
    for kw in (
        {"memory": "cell"},
        {"fusion": "residual"},
        {"temporal_norm": "cosine"},
        {"spatial_norm": "softmax"},
        {"temperature": 0.1},
    ):
        other = SeqRelocNet(**TINY, **kw).eval()
        other.load_state_dict(base.state_dict())
        assert not torch.allclose(other(clip).global_logq, ref), kw
    basic = SeqRelocNet(content_augmentation=False, **TINY).eval()
    basic.load_state_dict(base.state_dict())
    assert not torch.allclose(basic(clip).global_logq, ref)
    # the VO branch does not depend on the content switches
    torch.testing.assert_close(basic(clip).relative_logq, base(clip).relative_logq)


def test_top_level_import():
    import geoloc

    assert geoloc.SeqRelocNet is SeqRelocNet


@pytest.mark.parametrize("memory", ["hidden", "cell"])
def test_the_parts_of_forward_give_forward(memory):
    # what a stream runs frame by frame (geoloc.localize) is forward_logq taken apart
    torch.manual_seed(0)
    net = build_model("lsg", **TINY, memory=memory, fusion="residual").eval()
    clip = make_clip(B=1, N=4)
    with torch.no_grad():
        glob, rel, _ = net.forward_logq(clip)
        x = net.encode(clip[0])
        state, outputs, cells = None, [], []
        for i in range(3):
            state = net.convlstm.step(
                net.convlstm.input_gates(net.fuse_pair(x[i : i + 1], x[i + 1 : i + 2])), state
            )
            outputs.append(state[0])
            cells.append(state[1])
        last, _ = net.global_logq(x[None, 3:], torch.stack(outputs, 1), torch.stack(cells, 1))
        torch.testing.assert_close(last[0, 0], glob[0, 3], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(net.vo_logq(outputs[-1])[0], rel[0, 2], atol=1e-5, rtol=1e-5)
