import pytest
import torch
import torch.nn.functional as F

from geoloc.models import ContentAugmentation
from tests.models.conftest import make_clip


def reference(raw, memory, temporal_norm="softmax", spatial_norm="cosine", temperature=1.0):
    """Eq. (2) with explicit loops over frames, hidden states and channels."""
    B, N, C = raw.shape[:3]
    M = memory.shape[1]
    out = torch.zeros_like(raw)
    for b in range(B):
        for t in range(N):
            x = raw[b, t]
            cos_t = torch.stack(
                [F.cosine_similarity(x.flatten(), memory[b, i].flatten(), 0) for i in range(M)]
            )
            if temporal_norm == "softmax":
                a_t = torch.softmax(cos_t / temperature, 0)
            else:
                a_t = cos_t / cos_t.abs().sum()
            for i in range(M):
                a_s = torch.stack(
                    [
                        F.cosine_similarity(x[j].flatten(), memory[b, i, j].flatten(), 0)
                        for j in range(C)
                    ]
                )
                if spatial_norm == "softmax":
                    a_s = C * torch.softmax(a_s, 0)
                out[b, t] += a_t[i] * a_s[:, None, None] * memory[b, i]
    return out


@pytest.mark.parametrize("temporal_norm", ["softmax", "cosine"])
@pytest.mark.parametrize("spatial_norm", ["cosine", "softmax"])
def test_matches_equation_2(temporal_norm, spatial_norm):
    g = torch.Generator().manual_seed(1)
    raw = torch.randn(2, 3, 5, 2, 3, generator=g).relu()
    memory = torch.randn(2, 2, 5, 2, 3, generator=g).tanh()
    module = ContentAugmentation(temporal_norm, spatial_norm, temperature=0.5)
    out, _ = module(raw, memory)
    want = reference(raw, memory, temporal_norm, spatial_norm, temperature=0.5)
    torch.testing.assert_close(out, want, rtol=1e-5, atol=1e-6)


def test_weights_sum_as_documented(tiny_lsg):
    att = tiny_lsg(make_clip(2, 4), return_attention=True).attention
    # softmax over the N-1 hidden states: positive, one per frame
    assert (att.temporal > 0).all()
    torch.testing.assert_close(att.temporal.sum(-1), torch.ones(2, 4))
    # per-channel cosines are similarities, in [-1, 1]
    assert (att.spatial.abs() <= 1 + 1e-6).all()


def test_cosine_and_softmax_spatial_normalization():
    g = torch.Generator().manual_seed(2)
    raw, memory = torch.randn(1, 3, 4, 2, 2, generator=g), torch.randn(1, 2, 4, 2, 2, generator=g)
    _, w = ContentAugmentation("cosine", "softmax")(raw, memory)
    torch.testing.assert_close(w.temporal.abs().sum(-1), torch.ones(1, 3))
    torch.testing.assert_close(w.spatial.sum(-1), torch.full((1, 3, 2), 4.0))


def test_zero_maps_give_zero_similarity_not_nan():
    raw = torch.zeros(1, 2, 3, 2, 2)
    memory = torch.randn(1, 1, 3, 2, 2)
    out, w = ContentAugmentation("cosine")(raw.requires_grad_(), memory)
    assert torch.isfinite(out).all() and (w.spatial == 0).all()
    out.sum().backward()
    assert torch.isfinite(raw.grad).all()


def test_bad_arguments():
    with pytest.raises(ValueError, match="temporal_norm"):
        ContentAugmentation("l1")
    with pytest.raises(ValueError, match="spatial_norm"):
        ContentAugmentation("softmax", "sigmoid")
    with pytest.raises(ValueError, match="temperature"):
        ContentAugmentation(temperature=0.0)
    with pytest.raises(ValueError, match="differ"):
        ContentAugmentation()(torch.zeros(1, 2, 3, 2, 2), torch.zeros(1, 1, 3, 2, 3))
