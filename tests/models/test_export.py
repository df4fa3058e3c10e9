import pytest
import torch

from geoloc.models import build_model, export_model, load_exported, run_exported, save_exported
from tests.models.conftest import TINY, make_clip


@pytest.mark.parametrize("name", ["lsg", "posenet"])
def test_export_matches_eager(name, tmp_path):
    torch.manual_seed(0)
    model = build_model(name, **TINY).eval()
    program = export_model(model, make_clip(2, 3, 64, 96))
    path = save_exported(program, tmp_path / "model.pt2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt2"]  # no temp file left
    loaded = load_exported(path)
    clip = make_clip(3, 3, 64, 96, seed=5)  # another batch size: the batch is dynamic
    with torch.inference_mode():
        eager = model(clip)
    for prog in (program, loaded):
        got = run_exported(prog, clip)
        torch.testing.assert_close(got.global_logq, eager.global_logq, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(
            got.global_poses.tensor(), eager.global_poses.tensor(), rtol=1e-5, atol=1e-6
        )
        if eager.relative_logq is None:
            assert got.relative_logq is None
        else:
            torch.testing.assert_close(got.relative_logq, eager.relative_logq, rtol=1e-5, atol=1e-6)


def test_export_refuses_training_mode():
    model = build_model("lsg", **TINY)
    with pytest.raises(ValueError, match="training mode"):
        export_model(model, make_clip())


def test_export_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_exported(tmp_path / "none.pt2")
    model = build_model("posenet", **TINY).eval()
    program = export_model(model, make_clip(1, 1), dynamic_batch=False)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        save_exported(program, tmp_path / "no" / "model.pt2")
