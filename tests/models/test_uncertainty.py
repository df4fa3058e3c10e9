"""Pose heads with uncertainty: log-scales per pose, floored, started where the loss starts,
and carried through export."""

from __future__ import annotations

import warnings

import pytest
import torch

from geoloc.models import build_model, export_model, run_exported
from geoloc.models.heads import LOG_SCALE_MIN, PoseHead, split_log_scales

SMALL = {"backbone": "resnet18", "width": 0.0625, "fc_hidden": 32}


def _model(name: str, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return build_model(name, uncertainty=True, **SMALL, **kw).eval()


@pytest.mark.parametrize("name", ["posenet", "mapnet", "lsg"])
def test_every_model_predicts_a_pair_per_pose(name: str) -> None:
    model = _model(name)
    clip = torch.rand(2, 3, 3, 64, 64)
    out = model(clip)
    assert out.global_log_scale is not None and out.global_log_scale.shape == (2, 3, 2)
    assert out.global_logq.shape == (2, 3, 6)
    if name == "lsg":
        assert out.relative_log_scale is not None and out.relative_log_scale.shape == (2, 2, 2)
    assert model.build_config()["uncertainty"] is True
    model.init_log_scales(-2.0, 0.5)
    s = model(clip).global_log_scale
    torch.testing.assert_close(s, torch.tensor([-2.0, 0.5]).expand_as(s))


def test_without_uncertainty_nothing_is_added() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_model("lsg", **SMALL).eval()
    out = model(torch.rand(1, 2, 3, 64, 64))
    assert out.global_log_scale is None and out.relative_log_scale is None
    assert "uncertainty" not in model.build_config()
    assert not any("log_scale" in k for k in model.state_dict())


def test_the_floor_is_smooth_and_never_crossed() -> None:
    head = PoseHead(4, 8, uncertainty=True)
    with torch.no_grad():
        head.fc_log_scale.bias.fill_(-50.0)
    x = torch.randn(16, 4, requires_grad=True)
    s = head(x)[:, 6:]
    assert bool((s >= LOG_SCALE_MIN).all()) and float(s.max()) < LOG_SCALE_MIN + 1e-6
    with torch.no_grad():
        head.fc_log_scale.bias.fill_(LOG_SCALE_MIN)
    s = head(x)[:, 6:]
    s.sum().backward()  # at the floor itself the gradient is half of what it is far above
    assert float(head.fc_log_scale.bias.grad.min()) > 0
    with pytest.raises(ValueError, match="must be >"):
        head.init_log_scales(LOG_SCALE_MIN - 1, 0.0)
    with pytest.raises(ValueError, match="6 or 8"):
        split_log_scales(torch.zeros(3, 7))


def test_export_carries_the_scales() -> None:
    model = _model("lsg")
    clip = torch.rand(1, 3, 3, 64, 64)
    exported = run_exported(export_model(model, clip, dynamic_batch=False), clip)
    eager = model(clip)
    assert exported.global_log_scale is not None and eager.global_log_scale is not None
    torch.testing.assert_close(exported.global_log_scale, eager.global_log_scale)
    torch.testing.assert_close(exported.relative_log_scale, eager.relative_log_scale)
