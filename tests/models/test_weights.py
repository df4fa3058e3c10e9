import warnings

import pytest
import torch
import torchvision

from geoloc.models import RandomInitWarning, build_model, build_trunk
from geoloc.models.backbone import imagenet_weights_path


def test_random_init_warns_exactly_once_per_model():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        build_model("lsg", backbone="resnet18", width=0.125)
    ours = [w for w in caught if issubclass(w.category, RandomInitWarning)]
    assert len(ours) == 1
    assert "random weights" in str(ours[0].message)


def test_explicit_random_is_silent():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build_model("posenet", backbone="resnet18", width=0.125, weights="random")


def _torchvision_resnet18_state(seed=0):
    torch.manual_seed(seed)
    return torchvision.models.resnet18().state_dict()  # includes fc.*, which is ignored


def test_weights_from_file(tmp_path):
    state = _torchvision_resnet18_state()
    path = tmp_path / "r18.pth"
    torch.save(state, path)
    model = build_model("lsg", backbone="resnet18", weights=str(path))
    for k, v in model.trunk.state_dict().items():
        torch.testing.assert_close(v, state[k], msg=k)
    # the other layers are not touched by the file: MSRA, zero biases
    assert (model.vo_head.fc.bias == 0).all()


def test_weights_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"missing\.pth"):
        build_trunk("resnet18", weights=tmp_path / "missing.pth")
    path = tmp_path / "r18.pth"
    torch.save(_torchvision_resnet18_state(), path)
    with pytest.raises(ValueError, match="missing keys"):
        build_trunk("resnet34", weights=path)
    with pytest.raises(ValueError, match="has shape"):
        build_trunk("resnet18", width=0.5, weights=path)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"junk\.pth"):
        build_trunk("resnet18", weights=junk)
    with pytest.raises(ValueError, match="weights: expected"):
        build_trunk("resnet18", weights=3)


def test_imagenet_from_the_hub_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    with pytest.raises(FileNotFoundError, match="never downloads"):
        build_trunk("resnet18", weights="imagenet")
    path = imagenet_weights_path("resnet18")
    assert path.parent == tmp_path / "checkpoints" and path.name.startswith("resnet18-")
    path.parent.mkdir()
    state = _torchvision_resnet18_state(seed=1)
    torch.save(state, path)
    trunk = build_trunk("resnet18", weights="imagenet")
    torch.testing.assert_close(trunk.conv1.weight, state["conv1.weight"])
    with pytest.raises(ValueError, match=r"width=1\.0"):
        build_trunk("resnet18", width=0.5, weights="imagenet")
