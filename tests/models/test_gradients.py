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
