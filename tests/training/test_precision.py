"""Mixed precision on the CPU: bf16 and fp16 (with its gradient scaler) train and resume exactly."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from geoloc.runtime import checkpoint as ck
from geoloc.runtime.config import ConfigError, LossConfig, load_config
from geoloc.runtime.network import model_from_config
from geoloc.training.loop import train
from geoloc.training.losses import build_loss
from geoloc.training.step import ModelAndLoss, autocast
from tests.workflow import SCENE, write_config


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_mixed_precision_trains_and_resumes_exactly(
    scene_root: Path, tmp_path: Path, precision: str
) -> None:
    cfg = write_config(
        tmp_path / "c.yaml",
        data={"validation": "none"},  # a validation at the first half's end would draw RNG
        train={"precision": precision, "max_steps": 4, "checkpoint_every": 2},
    )
    kw = {"dataset": "7scenes", "root": scene_root, "scene": SCENE, "progress": False}
    whole = train(cfg, out=tmp_path / "whole", **kw)
    train(cfg, out=tmp_path / "split", max_steps=2, **kw)
    resumed = train(cfg, out=tmp_path / "split", max_steps=4, resume=True, **kw)
    assert whole.step == resumed.step == 4
    assert whole.final_loss == resumed.final_loss and torch.isfinite(torch.tensor(whole.final_loss))
    a, b = (ck.load_checkpoint(tmp_path / r / "last.pt") for r in ("whole", "split"))
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
        assert not v.is_floating_point() or v.dtype == torch.float32, k  # weights stay float32
    if precision == "fp16":
        assert a["scaler"]["scale"] == b["scaler"]["scale"] > 0
        assert a["scaler"]["_growth_tracker"] == b["scaler"]["_growth_tracker"]
    else:
        assert "scaler" not in a


def test_fp16_resume_needs_the_scaler_state(scene_root: Path, tmp_path: Path) -> None:
    cfg = write_config(tmp_path / "c.yaml", train={"precision": "fp16", "max_steps": 2})
    kw = {"dataset": "7scenes", "root": scene_root, "scene": SCENE, "progress": False}
    out = tmp_path / "run"
    train(cfg, out=out, **kw)
    state = ck.load_checkpoint(out / "last.pt")
    del state["scaler"]
    ck.save_checkpoint(out / "last.pt", {k: v for k, v in state.items() if k != "format"})
    with pytest.raises(ck.CheckpointError, match="no gradient scaler state"):
        train(cfg, out=out, max_steps=3, resume=True, **kw)


def test_heads_attention_and_loss_stay_float32_under_autocast() -> None:
    cfg = load_config("configs/tiny.yaml")
    net = model_from_config(cfg.model, "random")
    loss = build_loss("lsg", LossConfig(beta=-3.0, gamma=0.0), joint=True)
    module = ModelAndLoss(net, loss)
    clip = torch.rand(2, 3, 3, 64, 96)
    poses = torch.tensor([0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]).repeat(2, 3, 1)
    for precision in ("bf16", "fp16"):
        with autocast(torch.device("cpu"), precision):
            out = net(clip, return_attention=True)
            total, parts = module(clip, poses)
        assert out.global_logq.dtype == out.relative_logq.dtype == torch.float32, precision
        assert out.attention.temporal.dtype == torch.float32, precision
        assert total.dtype == torch.float32 and torch.isfinite(total), precision
        assert all(v.dtype == torch.float32 for v in parts.values()), precision


def test_precision_is_checked() -> None:
    with pytest.raises(
        ConfigError, match=r"'train.precision' must be one of 'fp32', 'bf16', 'fp16'"
    ):
        load_config(overrides={"train": {"precision": "fp8"}})
    with pytest.raises(ValueError, match="precision: expected one of"):
        autocast(torch.device("cpu"), "int8")


def test_train_compile_compiles_the_networks_tensor_part(
    scene_root: Path, tmp_path: Path, monkeypatch
) -> None:
    compiled = []

    def fake_compile(fn):  # torch.compile itself takes minutes on a CPU: check the wiring
        compiled.append(fn)
        return fn

    monkeypatch.setattr(torch, "compile", fake_compile)
    cfg = write_config(tmp_path / "c.yaml", train={"compile": True, "max_steps": 1})
    train(cfg, dataset="7scenes", root=scene_root, scene=SCENE, out=tmp_path / "r", progress=False)
    assert [f.__name__ for f in compiled] == ["forward_logq"]
