"""Training from the frame cache: uint8 clips transformed on the device, resumed exactly."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from geoloc.data import FramePool, open_scene, prepare_frames
from geoloc.data.synth import SynthConfig, synthesize_scene
from geoloc.evaluation import evaluate
from geoloc.runtime import checkpoint as ck
from geoloc.training.loop import train
from tests.workflow import SCENE, write_config


def test_training_reads_the_cache_and_resumes_exactly(tmp_path: Path) -> None:
    root = tmp_path / "scenes"
    synthesize_scene(
        root,
        SynthConfig(name=SCENE, size=(64, 48), train_seqs=2, test_seqs=1, val_seqs=0, frames=14),
    )
    prepare_frames(open_scene("7scenes", root, SCENE), size=48)
    cfg = write_config(
        tmp_path / "c.yaml",
        data={
            "crop": "random",
            "color_jitter": [0.3, 0.3, 0.3, 0.05],
            "frame_cache": "require",
            # no validation at the end of the first half: it would draw from the RNG there
            "validation": "none",
        },
        train={"max_steps": 4, "checkpoint_every": 2},
    )
    kw = {"dataset": "7scenes", "root": root, "scene": SCENE, "progress": False}
    whole = train(cfg, out=tmp_path / "whole", **kw)
    run = json.loads((tmp_path / "whole" / "run.json").read_text())
    assert run["train_frames_from"] == "frame cache" and run["validation"] == "none"
    train(cfg, out=tmp_path / "split", max_steps=2, **kw)
    resumed = train(cfg, out=tmp_path / "split", max_steps=4, resume=True, **kw)
    assert whole.final_loss == resumed.final_loss
    a, b = (ck.load_checkpoint(tmp_path / r / "last.pt")["model"] for r in ("whole", "split"))
    assert all(torch.equal(v, b[k]) for k, v in a.items())
    ev = evaluate(
        dataset="7scenes", root=root, scene=SCENE, out=tmp_path / "ev", run=tmp_path / "whole"
    )
    assert ev.metrics["frames"] == 14

    decoded = write_config(
        tmp_path / "d.yaml", data={"frame_cache": "off", "preload_mib": 0}, train={"max_steps": 1}
    )
    train(decoded, out=tmp_path / "decoded", **kw)
    run = json.loads((tmp_path / "decoded" / "run.json").read_text())
    assert run["train_frames_from"] == "image files"


def test_frames_held_in_memory_train_the_same_weights(scene_root: Path, tmp_path: Path) -> None:
    """Preloaded frames (the default when they fit) give the run that decodes every clip gives,
    bit for bit, random crops and validation included."""
    kw = {"dataset": "7scenes", "root": scene_root, "scene": SCENE, "progress": False}
    runs = {}
    for name, mib in (("memory", 1024), ("image files", 0)):
        cfg = write_config(
            tmp_path / f"{mib}.yaml",
            data={"crop": "random", "preload_mib": mib},
            train={"max_steps": 4, "validate_every": 2},
        )
        runs[name] = train(cfg, out=tmp_path / str(mib), **kw)
        run = json.loads((tmp_path / str(mib) / "run.json").read_text())
        assert run["train_frames_from"] == name
    a, b = (ck.load_checkpoint(r.last_checkpoint)["model"] for r in runs.values())
    assert all(torch.equal(v, b[k]) for k, v in a.items())
    assert runs["memory"].best == runs["image files"].best


def test_runs_sharing_a_frame_pool_decode_once_and_train_the_same(
    scene_root: Path, tmp_path: Path
) -> None:
    kw = {"dataset": "7scenes", "root": scene_root, "scene": SCENE}
    cfg = write_config(tmp_path / "c.yaml", train={"max_steps": 2, "validate_every": 1})
    pool = FramePool()
    shared = [
        train(cfg, out=tmp_path / f"pooled{k}", frame_pool=pool, progress=False, **kw)
        for k in range(2)
    ]
    trained_on = pool.decoded
    alone = train(cfg, out=tmp_path / "alone", progress=False, **kw)
    for run in shared:
        a, b = (ck.load_checkpoint(r.last_checkpoint)["model"] for r in (run, alone))
        assert all(torch.equal(v, b[k]) for k, v in a.items())
    ev = {
        name: evaluate(**kw, out=tmp_path / f"ev-{name}", run=tmp_path / "alone", frame_pool=p)
        for name, p in (("pooled", pool), ("alone", None))
    }
    assert ev["pooled"].metrics == ev["alone"].metrics
    scene = open_scene("7scenes", scene_root, SCENE)
    splits = ("train", "val", "test")
    assert trained_on == sum(len(scene.sequences(s)) for s in splits[:2] if scene.has_split(s))
    assert pool.decoded == trained_on + len(scene.sequences("test"))
