import pytest
import torch

from geoloc.models import SeqRelocNet, build_model
from tests.models.conftest import TINY, make_clip


@pytest.mark.parametrize(("H", "W", "bad"), [(64, 70, "70"), (256, 341, "341"), (16, 64, "16")])
def test_sizes_not_multiple_of_32(tiny_lsg, H, W, bad):
    with pytest.raises(ValueError, match=rf"{H}x{W}.*{bad} is not a positive multiple of 32"):
        tiny_lsg(torch.zeros(1, 2, 3, H, W))


def test_341_suggests_320_or_352(tiny_lsg):
    with pytest.raises(ValueError, match="320 or 352"):
        tiny_lsg(torch.zeros(1, 2, 3, 256, 341))


def test_bad_clips(tiny_lsg):
    with pytest.raises(ValueError, match=r"\(B, N, 3, H, W\)"):
        tiny_lsg(torch.zeros(2, 3, 64, 64))
    with pytest.raises(ValueError, match=r"\(B, N, 3, H, W\)"):
        tiny_lsg(torch.zeros(1, 2, 1, 64, 64))
    with pytest.raises(ValueError, match="floating-point"):
        tiny_lsg(torch.zeros(1, 2, 3, 64, 64, dtype=torch.uint8))
    with pytest.raises(ValueError, match="at least 2 frames"):
        tiny_lsg(make_clip(1, 1))
    with pytest.raises(ValueError, match=r"torch\.Tensor"):
        tiny_lsg([[0.0]])


def test_posenet_accepts_single_frames():
    assert build_model("posenet", **TINY)(make_clip(2, 1)).global_logq.shape == (2, 1, 6)


def test_factory_errors():
    with pytest.raises(ValueError, match="model: expected one of"):
        build_model("vidloc")
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['content_augmentation'\]"):
        build_model("posenet", content_augmentation=False, **TINY)
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['hidden'\]"):
        build_model("lsg", hidden=3, **TINY)
    with pytest.raises(ValueError, match="backbone"):
        build_model("lsg", backbone="resnet50", weights="random")
    with pytest.raises(ValueError, match="width"):
        build_model("lsg", width=0.0, weights="random")
    with pytest.raises(ValueError, match="width"):
        build_model("lsg", width=0.001, weights="random")
    with pytest.raises(ValueError, match="fusion"):
        SeqRelocNet(fusion="sum", **TINY)
    with pytest.raises(ValueError, match="memory"):
        SeqRelocNet(memory="output", **TINY)
    with pytest.raises(ValueError, match="kernel_size"):
        SeqRelocNet(lstm_kernel=2, **TINY)
    with pytest.raises(ValueError, match="dropout"):
        SeqRelocNet(dropout=1.0, **TINY)


def test_return_attention_without_attention():
    with pytest.raises(ValueError, match="content_augmentation=False"):
        build_model("lsg", content_augmentation=False, **TINY)(make_clip(), return_attention=True)
    with pytest.raises(ValueError, match="posenet has no content attention"):
        build_model("posenet", **TINY)(make_clip(), return_attention=True)


def test_build_config_rebuilds_the_same_network():
    model = build_model("lsg", fusion="residual", **TINY)
    config = model.build_config()
    assert config["content_augmentation"] is True and config["name"] == "lsg"
    again = build_model(**config, weights="random")
    again.load_state_dict(model.state_dict())
    model.eval()
    again.eval()
    clip = make_clip(1, 3)
    torch.testing.assert_close(again(clip).global_logq, model(clip).global_logq)
    basic = build_model("lsg", content_augmentation=False, **TINY).build_config()
    assert build_model(**basic, weights="random").attention is None
    posenet = build_model("mapnet", **TINY).build_config()
    assert build_model(**posenet, weights="random").name == "mapnet"
