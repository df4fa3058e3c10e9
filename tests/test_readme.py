"""The README's Python examples run as written and do what their comments say."""

import re
from pathlib import Path

import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def _run(block: str, **given) -> dict:
    namespace: dict = dict(given)
    exec(compile(block, str(README), "exec"), namespace)
    return namespace


def test_readme_has_the_localize_network_and_geometry_examples():
    blocks = _blocks()
    assert len(blocks) == 3, "update this test when the README's Python examples change"
    assert "Relocalizer" in blocks[0]
    assert "SeqRelocNet" in blocks[1] and "PoseGraph" in blocks[1]
    assert "matrix_to_pose" in blocks[2]


def test_localize_example(tmp_path, monkeypatch):
    # the tour's run folder, from a few steps on a tiny scene, and frames of its test sequence
    from geoloc.data.images import read_image
    from geoloc.data.synth import SynthConfig, synthesize_scene
    from geoloc.localize.frames import list_images
    from geoloc.training.loop import train
    from tests.workflow import write_config

    room = synthesize_scene(
        tmp_path / "scenes",
        SynthConfig(name="room", size=(64, 48), train_seqs=1, test_seqs=1, val_seqs=1, frames=8),
    )
    cfg = write_config(tmp_path / "c.yaml", train={"max_steps": 1, "validate_every": 1})
    monkeypatch.chdir(tmp_path)
    train(cfg, dataset="7scenes", root="scenes", scene="room", out="runs/room-lsg", progress=False)
    frames = [read_image(p) for p in list_images(room / "seq-02")]
    ns = _run(_blocks()[0], frames=frames, frame=frames[0], stamp=0)
    assert ns["trajectory"].poses.lshape == (8,)
    assert ns["pose"].lshape == () and ns["pose"].ltype.__class__.__name__ == "SE3Type"


def test_network_and_pose_graph_example(capsys):
    ns = _run(_blocks()[1])
    out, graph, refined, result = ns["out"], ns["graph"], ns["refined"], ns["result"]
    assert out.global_poses.lshape == (1, 5) and out.relative_poses.lshape == (1, 4)
    assert refined.lshape == (1, 5)
    assert bool(result.converged.all())
    # the optimum is no worse than the network's own poses, which is where LM starts
    assert float(result.cost) <= float(graph.cost(out.global_poses.double()))
    printed = capsys.readouterr().out.split()
    assert printed[0] == "tensor([True])"


def test_geometry_example():
    ns = _run(_blocks()[2])
    P, v, T01, P1 = ns["P"], ns["v"], ns["T01"], ns["P1"]
    assert P.lshape == (2,) and v.shape == (2, 6)
    torch.testing.assert_close(v[1, :3], torch.tensor([0.1, 0.0, 0.2], dtype=torch.float64))
    torch.testing.assert_close(
        T01.translation(), torch.tensor([0.1, 0.0, 0.2], dtype=torch.float64)
    )
    torch.testing.assert_close(P1.tensor(), P[1].tensor())
    assert float(ns["t_err"]) < 1e-12 and float(ns["r_err"]) < 1e-6
    assert (ns["D"].beta.item(), ns["D"].gamma.item()) == (-3.0, 0.0)
