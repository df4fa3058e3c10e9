import pytest
import torch

from geoloc.models import build_model
from tests.models.conftest import TINY, make_clip


@pytest.mark.parametrize("name", ["lsg", "posenet"])
def test_clip_outputs_do_not_depend_on_the_batch(name):
    torch.manual_seed(0)
    model = build_model(name, **TINY)
    # move BatchNorm running statistics away from their initial values first
    with torch.no_grad():
        model.train()
        model(make_clip(2, 3, seed=10))
    model.eval()
    clips = make_clip(3, 3, seed=1)
    with torch.inference_mode():
        together = model(clips)
        for b in range(3):
            alone = model(clips[b : b + 1])
            torch.testing.assert_close(
                alone.global_logq[0], together.global_logq[b], rtol=1e-4, atol=1e-5
            )
            if alone.relative_logq is not None:
                torch.testing.assert_close(
                    alone.relative_logq[0], together.relative_logq[b], rtol=1e-4, atol=1e-5
                )


def test_frames_do_not_leak_between_clips(tiny_lsg):
    tiny_lsg.eval()
    clips = make_clip(2, 3, seed=3)
    changed = clips.clone()
    changed[1] = make_clip(1, 3, seed=4)[0]
    with torch.inference_mode():
        a, b = tiny_lsg(clips), tiny_lsg(changed)
    torch.testing.assert_close(a.global_logq[0], b.global_logq[0], rtol=1e-4, atol=1e-5)
    assert not torch.allclose(a.global_logq[1], b.global_logq[1])
