import pytest
import torch

from geoloc.models import build_model
from tests.models.conftest import TINY, make_clip


@pytest.mark.parametrize(
    ("name", "kw"),
    [
        ("lsg", {}),
        ("lsg", {"fusion": "concat", "memory": "cell"}),
        ("lsg", {"content_augmentation": False}),
        ("posenet", {"dropout": 0.0}),
    ],
)
def test_every_parameter_gets_a_gradient(name, kw):
    torch.manual_seed(0)
    model = build_model(name, **TINY, **kw).train()
    out = model(make_clip(2, 3))
    loss = out.global_logq.square().sum()
    if out.relative_logq is not None:
        loss = loss + out.relative_logq.square().sum()
    loss.backward()
    dead = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert dead == []
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def test_global_loss_reaches_the_vo_branch_through_attention(tiny_lsg):
    out = tiny_lsg(make_clip(1, 3))
    out.global_logq.sum().backward()
    assert tiny_lsg.convlstm.hidden_conv.weight.grad.abs().sum() > 0


def test_vo_trunk_gradient_off_stops_only_the_vo_branch_at_the_trunk():
    torch.manual_seed(0)
    on = build_model("lsg", **TINY).train()
    torch.manual_seed(0)
    off = build_model("lsg", **TINY, vo_trunk_gradient=False).train()
    clip = make_clip(1, 3)
    a, b = on(clip), off(clip)
    assert torch.equal(a.global_logq, b.global_logq)  # the same network, the same forward pass
    assert torch.equal(a.relative_logq, b.relative_logq)
    b.relative_logq.square().sum().backward()  # the VO term alone
    trunk = [p.grad for p in off.trunk.parameters()]
    assert all(g is None or not g.abs().sum() > 0 for g in trunk)
    assert off.vo_fusion[0].conv1.weight.grad.abs().sum() > 0
    off.zero_grad()
    off(clip).global_logq.sum().backward()  # the global term still trains the trunk
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in off.trunk.parameters())
    assert build_model(**off.build_config(), weights="random").vo_trunk_gradient is False
