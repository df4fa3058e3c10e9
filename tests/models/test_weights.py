import warnings
from pathlib import Path
from urllib.error import URLError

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


def _fake_imagenet(path, seed=1):
    """A state dict of torchvision's ResNet34 keys, saved where torchvision caches the file."""
    torch.manual_seed(seed)
    state = torchvision.models.resnet34().state_dict()
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(state, path)
    return state


def test_imagenet_uses_the_torch_hub_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    path = imagenet_weights_path("resnet34")
    # torchvision's own file name for ResNet34_Weights.IMAGENET1K_V1, under $TORCH_HOME
    assert path == tmp_path / "hub" / "checkpoints" / "resnet34-b627a593.pth"
    state = _fake_imagenet(path)

    def no_download(*args, **kwargs):
        raise AssertionError("the cached file must be used, not downloaded")

    monkeypatch.setattr(torch.hub, "download_url_to_file", no_download)
    trunk = build_trunk("resnet34", weights="imagenet")
    torch.testing.assert_close(trunk.layer4[2].conv2.weight, state["layer4.2.conv2.weight"])
    with pytest.raises(ValueError, match=r"width=1\.0"):
        build_trunk("resnet34", width=0.5, weights="imagenet")


def test_imagenet_downloads_through_torchvision_when_not_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    calls = []

    def fake_download(url, dst, hash_prefix=None, progress=True):
        calls.append((url, progress))
        _fake_imagenet(Path(dst), seed=2)

    monkeypatch.setattr(torch.hub, "download_url_to_file", fake_download)
    trunk = build_trunk("resnet34", weights="imagenet")
    assert calls == [(torchvision.models.ResNet34_Weights.IMAGENET1K_V1.url, True)]
    assert imagenet_weights_path("resnet34").is_file()  # cached for the next time
    build_trunk("resnet34", weights="imagenet")
    assert len(calls) == 1
    assert trunk.conv1.weight.shape == (64, 3, 7, 7)


def test_imagenet_offline_says_where_to_put_the_file(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))

    def offline(*args, **kwargs):
        raise URLError("[Errno -3] Temporary failure in name resolution")

    monkeypatch.setattr(torch.hub, "download_url_to_file", offline)
    expected = tmp_path / "hub" / "checkpoints" / "resnet34-b627a593.pth"
    with pytest.raises(FileNotFoundError) as err:
        build_trunk("resnet34", weights="imagenet")
    message = str(err.value)
    assert str(expected) in message and "could not be downloaded" in message
    assert torchvision.models.ResNet34_Weights.IMAGENET1K_V1.url in message
    assert "name resolution" in message


def test_imagenet_truncated_cache_file(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    path = imagenet_weights_path("resnet18")
    path.parent.mkdir(parents=True)
    path.write_bytes(b"PK\x03\x04 cut short")
    with pytest.raises(ValueError, match=r"resnet18-f37072fd\.pth.*delete it"):
        build_trunk("resnet18", weights="imagenet")
