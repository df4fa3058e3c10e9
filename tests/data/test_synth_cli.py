"""``geoloc synth``: options reach the generator; bad input exits 1 with a named error."""

from __future__ import annotations

import json
from pathlib import Path

from geoloc.cli import main

TINY = ["--size", "32x24", "--frames", "2", "--train-seqs", "1", "--test-seqs", "1"]


def test_synth_writes_scene(tmp_path: Path, capsys) -> None:
    args = ["synth", "--out", str(tmp_path), "--name", "demo", "--seed", "3", *TINY]
    extra = [
        "--val-seqs",
        "0",
        "--no-lookalike",
        "--textureless-strength",
        "0.25",
        "--texel",
        "0.05",
        "--glance-speed",
        "3",
        "--test-walks",
        "1",
    ]
    assert main([*args, *extra]) == 0
    root = tmp_path / "demo"
    assert capsys.readouterr().out.strip() == str(root)
    config = json.loads((root / "scene.json").read_text())["config"]
    assert config["seed"] == 3 and config["size"] == [32, 24] and config["frames"] == 2
    assert config["lookalike"] is False and config["textureless_strength"] == 0.25
    assert config["val_seqs"] == 0 and config["texel_m"] == 0.05 and config["glance_speed"] == 3.0
    assert config["test_walks"] == 1 and config["train_walks"] == 0
    assert sorted(p.name for p in (root / "seq-02").iterdir())[0] == "frame-000000.color.png"


def test_synth_errors(tmp_path: Path, capsys) -> None:
    args = ["synth", "--out", str(tmp_path), *TINY, "--texel", "0.05"]
    assert main([*args, "--repetitive-strength", "2"]) == 1
    assert "repetitive_strength" in capsys.readouterr().err
    assert main(args) == 0
    assert main(args) == 1
    assert "already exists" in capsys.readouterr().err
    assert main([*args, "--overwrite"]) == 0
