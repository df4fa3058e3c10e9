"""Ablation variants: one table, expanded by the config, and what each one switches in the
network, the training loss and evaluation."""

from __future__ import annotations

from pathlib import Path

import pytest

from geoloc.evaluation.evaluator import evaluate
from geoloc.runtime.checkpoint import load_checkpoint
from geoloc.runtime.config import ConfigError, config_from_dict
from geoloc.runtime.network import model_from_config
from geoloc.runtime.variants import BASELINE, VARIANTS
from geoloc.training.loop import train
from tests.workflow import SCENE, write_config

# variant: (content augmentation, L_joint, test-time PGO by default)
EXPECTED = {
    "basic": (False, False, False),
    "content": (True, False, False),
    "full": (True, True, True),
}


def test_the_variant_table() -> None:
    table = {
        n: (v.content_augmentation, v.joint_loss, v.test_time_pgo) for n, v in VARIANTS.items()
    }
    assert table == EXPECTED


@pytest.mark.parametrize("variant", list(EXPECTED))
def test_variant_switches_network_loss_and_pgo(
    variant: str, scene_root: Path, tmp_path: Path
) -> None:
    content, joint, pgo = EXPECTED[variant]
    cfg = write_config(tmp_path / "c.yaml", model={"variant": variant}, train={"max_steps": 1})
    where = {"dataset": "7scenes", "root": scene_root, "scene": SCENE}
    run = train(cfg, **where, out=tmp_path / "run", progress=False)
    assert run.config.model.switches == VARIANTS[variant]
    assert (model_from_config(run.config.model, "random").attention is not None) is content
    loss_state = load_checkpoint(run.last_checkpoint)["loss"]
    assert ("joint_distance.beta" in loss_state) is joint
    m = evaluate(**where, out=tmp_path / "eval", run=tmp_path / "run", plots=False).metrics
    assert m["pgo"]["enabled"] is pgo
    assert m["run"]["variant"] == variant


@pytest.mark.parametrize("name", ["posenet", "mapnet"])
def test_baselines_have_none_of_the_parts(name: str) -> None:
    cfg = config_from_dict({"model": {"name": name}, "data": {"steps": 3}})
    assert cfg.model.variant == "full" and cfg.model.switches == BASELINE
    with pytest.raises(ConfigError, match=rf"'model\.variant' must be 'full' for {name}"):
        config_from_dict({"model": {"name": name, "variant": "basic"}})


def test_config_rejects_unknown_variants_and_a_second_switch() -> None:
    with pytest.raises(ConfigError, match=r"'model\.variant' must be one of 'basic', 'content'"):
        config_from_dict({"model": {"variant": "nopgo"}})
    with pytest.raises(ConfigError, match=r"model\.variant switches it"):
        config_from_dict({"model": {"options": {"content_augmentation": False}}})
