import math

import torch
from torch import nn

from geoloc.models import build_model


def test_msra_initialization_outside_the_trunk():
    torch.manual_seed(0)
    model = build_model("lsg", backbone="resnet18", width=0.5, weights="random")
    conv = model.vo_fusion[0].conv1
    fan_out = conv.out_channels * 9
    assert abs(conv.weight.std().item() / math.sqrt(2 / fan_out) - 1) < 0.05
    fc = model.global_head.fc
    assert abs(fc.weight.std().item() / math.sqrt(2 / fc.in_features) - 1) < 0.05
    for part in (
        model.vo_fusion,
        model.convlstm,
        model.vo_head,
        model.estimator,
        model.global_head,
    ):
        for m in part.modules():
            if isinstance(m, nn.Conv2d | nn.Linear) and m.bias is not None:
                assert (m.bias == 0).all()
            if isinstance(m, nn.BatchNorm2d):
                assert (m.weight == 1).all() and (m.bias == 0).all()
