"""Parameter counts of the default (ResNet34, width 1) model against the paper's layer sizes.

The expected numbers are computed here from layer shapes, independently of the model code.
docs/model.md quotes them.
"""

import torchvision

from geoloc.models import ResNetTrunk, build_model


def conv(c_in, c_out, k, bias=False):
    return c_in * c_out * k * k + (c_out if bias else 0)


def bn(c):
    return 2 * c


def basic_block(c_in, c):
    proj = conv(c_in, c, 1) + bn(c) if c_in != c else 0
    return conv(c_in, c, 3) + bn(c) + conv(c, c, 3) + bn(c) + proj


def head(c, hidden=2048):
    return c * hidden + hidden + 2 * (hidden * 3 + 3)


C = 512
EXPECTED = {
    "trunk": 21_284_672,  # torchvision resnet34 (21,797,672) without its FC 512->1000
    "vo_fusion": basic_block(2 * C, C) + 2 * basic_block(C, C),
    "convlstm": conv(2 * C, 4 * C, 3, bias=True),
    "vo_head": head(C),
    "estimator": 2 * (conv(C, C, 3) + bn(C)),
    "global_head": head(C),
}


def test_default_lsg_counts():
    model = build_model("lsg", weights="random")
    counts = model.parameter_counts()
    assert counts == EXPECTED
    assert counts["vo_fusion"] == 17_046_528
    assert counts["convlstm"] == 18_876_416
    assert counts["estimator"] == 4_720_640
    assert counts["vo_head"] + counts["global_head"] == 2_125_836
    assert sum(counts.values()) == sum(p.numel() for p in model.parameters()) == 64_054_092


def test_trunk_matches_torchvision():
    for name, ctor in (
        ("resnet18", torchvision.models.resnet18),
        ("resnet34", torchvision.models.resnet34),
    ):
        tv = ctor()
        tv_count = sum(p.numel() for n, p in tv.named_parameters() if not n.startswith("fc."))
        assert sum(p.numel() for p in ResNetTrunk(name).parameters()) == tv_count
    assert EXPECTED["trunk"] == tv_count


def test_concat_fusion_widens_the_first_estimator_conv():
    model = build_model("lsg", fusion="concat", weights="random")
    assert model.parameter_counts()["estimator"] == EXPECTED["estimator"] + conv(C, C, 3)
    assert conv(C, C, 3) == 2_359_296


def test_posenet_counts():
    model = build_model("posenet", weights="random")
    assert model.parameter_counts() == {"trunk": EXPECTED["trunk"], "head": head(C)}
    mapnet = build_model("mapnet", weights="random")
    assert mapnet.parameter_counts() == model.parameter_counts()


def test_basic_variant_has_same_parameters():
    # content augmentation is parameter-free; "basic" only changes what the estimator sees
    small = {"backbone": "resnet18", "width": 0.25, "weights": "random"}
    basic = build_model("lsg", content_augmentation=False, **small)
    full = build_model("lsg", **small)
    assert basic.parameter_counts() == full.parameter_counts()
