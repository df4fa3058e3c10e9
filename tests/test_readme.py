"""The README's Python examples run as written and do what their comments say."""

import re
from pathlib import Path

import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def _run(block: str) -> dict:
    namespace: dict = {}
    exec(compile(block, str(README), "exec"), namespace)
    return namespace


def test_readme_has_the_network_and_the_geometry_examples():
    blocks = _blocks()
    assert len(blocks) == 2, "update this test when the README's Python examples change"
    assert "SeqRelocNet" in blocks[0] and "PoseGraph" in blocks[0]
    assert "matrix_to_pose" in blocks[1]


def test_network_and_pose_graph_example(capsys):
    ns = _run(_blocks()[0])
    out, graph, refined, result = ns["out"], ns["graph"], ns["refined"], ns["result"]
    assert out.global_poses.lshape == (1, 5) and out.relative_poses.lshape == (1, 4)
    assert refined.lshape == (1, 5)
    assert bool(result.converged.all())
    # the optimum is no worse than the network's own poses, which is where LM starts
    assert float(result.cost) <= float(graph.cost(out.global_poses.double()))
    printed = capsys.readouterr().out.split()
    assert printed[0] == "tensor([True])"


def test_geometry_example():
    ns = _run(_blocks()[1])
    P, v, T01, P1 = ns["P"], ns["v"], ns["T01"], ns["P1"]
    assert P.lshape == (2,) and v.shape == (2, 6)
    torch.testing.assert_close(v[1, :3], torch.tensor([0.1, 0.0, 0.2], dtype=torch.float64))
    torch.testing.assert_close(
        T01.translation(), torch.tensor([0.1, 0.0, 0.2], dtype=torch.float64)
    )
    torch.testing.assert_close(P1.tensor(), P[1].tensor())
    assert float(ns["t_err"]) < 1e-12 and float(ns["r_err"]) < 1e-6
    assert (ns["D"].beta.item(), ns["D"].gamma.item()) == (-3.0, 0.0)
