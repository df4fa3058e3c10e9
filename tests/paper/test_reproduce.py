"""``geoloc reproduce`` end to end on a synthetic stand-in of 7-Scenes, tiny mode: table, resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import geoloc.paper.reproduce as rp
from geoloc.cli import main
from geoloc.cli.reproduce import BENCHMARKS as CLI_BENCHMARKS
from geoloc.data.synth import SynthConfig, synthesize_scene
from geoloc.runtime import checkpoint as ck
from geoloc.training import loop as training
from tests.workflow import deny_writes_in

SMALL = {"data": {"shorter_side": 48}}  # 64x48 stand-in frames, cropped to 64x32
QUICK = {**SMALL, "train": {"max_steps": 2}}


@pytest.fixture(scope="module")
def standin(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``chess`` and ``fire`` in the 7-Scenes layout: 2 training and 1 test sequence each."""
    root = tmp_path_factory.mktemp("7scenes")
    for seed, name in enumerate(("chess", "fire")):
        synthesize_scene(
            root,
            SynthConfig(
                name=name,
                size=(64, 48),
                seed=seed,
                train_seqs=2,
                test_seqs=1,
                val_seqs=0,
                frames=12,
            ),
        )
    return root


def test_reproduce_end_to_end_then_resume(standin: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    kw = {"scenes": ["chess", "fire"], "tiny": True, "overrides": QUICK, "progress": False}
    table = rp.reproduce("7scenes", standin, out, **kw)
    assert [r["row"] for r in table["rows"]] == ["chess", "fire"]  # no average: 2 of 7 scenes
    chess = table["rows"][0]
    assert set(chess["ours"]) == {"posenet", "mapnet", "lsg"}
    assert chess["paper"]["lsg"] == {
        "translation_m": 0.09,
        "rotation_deg": 3.28,
        "source": "Table 2, Ours",
    }
    assert chess["paper"]["posenet"]["source"] == "Table 1, PoseNet17"
    metrics = json.loads((out / "eval" / "fire" / "lsg" / "metrics.json").read_text())
    assert table["rows"][1]["ours"]["lsg"]["translation_m"] == metrics["median_translation_m"]
    assert metrics["pgo"]["enabled"] is True  # SeqRelocNet full: test-time PGO
    run = json.loads((out / "runs" / "chess" / "lsg" / "run.json").read_text())
    assert run["validation"] == "split" and run["val_sequences"] == []  # the paper's protocol
    assert run["train_sequences"] == ["seq-01", "seq-02"]
    assert run["train_frames_from"] == "frame cache"  # prepared before training
    assert (standin / "chess" / ".geoloc_cache" / "frames_48" / "seq-03.npy").is_file()
    text = (out / "table.md").read_text()
    assert "Tiny mode" in text and "| chess | " in text and "0.09 m, 3.28°" in text
    assert json.loads((out / "table.json").read_text()) == table

    # Done units are not run again.
    assert rp.reproduce("7scenes", standin, out, **kw) == table
    with pytest.raises(
        ValueError, match=r"holds another reproduction \(tiny: True there, False now"
    ):
        rp.reproduce("7scenes", standin, out, scenes=["chess"], progress=False)


def test_a_killed_unit_resumes_as_train_resume_does(
    standin: Path, tmp_path: Path, monkeypatch
) -> None:
    kw = {
        "scenes": ["fire"],
        "methods": ["lsg"],
        "tiny": True,
        "overrides": SMALL,
        "progress": False,
    }
    rp.reproduce("7scenes", standin, tmp_path / "whole", **kw)

    real = training.train_step

    def killed_at_step_5(learner, sample, lr, state, transform=None):
        if state.step == 4:
            raise KeyboardInterrupt  # after the checkpoint of step 3
        return real(learner, sample, lr, state, transform)

    monkeypatch.setattr(training, "train_step", killed_at_step_5)
    out = tmp_path / "killed"
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce("7scenes", standin, out, **kw)
    assert ck.load_checkpoint(out / "runs" / "fire" / "lsg" / "last.pt")["step"] == 3
    assert not (out / "done" / "fire" / "lsg.json").exists()
    monkeypatch.setattr(training, "train_step", real)
    table = rp.reproduce("7scenes", standin, out, **kw)
    unit = json.loads((out / "done" / "fire" / "lsg.json").read_text())
    assert unit["resumed"] is True and unit["steps"] == 6
    a, b = (
        ck.load_checkpoint(d / "runs" / "fire" / "lsg" / "last.pt")["model"]
        for d in (tmp_path / "whole", out)
    )
    assert all(torch.equal(v, b[k]) for k, v in a.items())  # as if never killed
    assert (
        table["rows"][0]["ours"]["lsg"]
        == json.loads((tmp_path / "whole" / "table.json").read_text())["rows"][0]["ours"]["lsg"]
    )


def test_cli_and_bad_input(standin: Path, tmp_path: Path, capsys) -> None:
    assert CLI_BENCHMARKS == tuple(rp.BENCHMARKS)
    base = ["reproduce", "7scenes", "--root", str(standin), "--out", str(tmp_path / "o")]
    assert main([*base, "--scenes", "kitchen", "--tiny"]) == 1
    assert "kitchen" in capsys.readouterr().err
    assert main([*base, "--methods", "lsg,vidloc", "--tiny"]) == 1
    assert (
        "--methods: expected some of posenet, mapnet, lsg, got ['vidloc']"
        in capsys.readouterr().err
    )
    assert main([*base, "--configs", str(tmp_path / "nowhere")]) == 1
    assert "nowhere: no such folder" in capsys.readouterr().err
    assert (
        main(
            [
                "reproduce",
                "robotcar",
                "--root",
                str(standin),
                "--out",
                str(tmp_path / "r"),
                "--scenes",
                "loop9",
            ]
        )
        == 1
    )
    assert "RobotCar scenes are" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing written before the checks pass


def test_robotcar_rows_are_the_test_traverses(tmp_path: Path) -> None:
    from geoloc.data.robotcar import ROBOTCAR_SPLITS
    from tests.data.fixtures import write_robotcar

    root = tmp_path / "robotcar"
    train_dates, test_dates = ROBOTCAR_SPLITS["loop"]
    for i, date in enumerate([*train_dates, *test_dates]):
        write_robotcar(root, date, 10, seed=i)
    small = {
        "data": {"shorter_side": 48, "scene_options": {"size": 48}},
        "train": {"max_steps": 2},
    }
    table = rp.reproduce(
        "robotcar", root, tmp_path / "out", scenes=["loop"], methods=["lsg"], tiny=True,
        overrides=small, progress=False,
    )  # fmt: skip
    assert table["statistic"] == "mean"
    assert [r["row"] for r in table["rows"]] == ["loop1", "loop2"]  # no average: no FULL rows
    metrics = json.loads((tmp_path / "out" / "eval" / "loop" / "lsg" / "metrics.json").read_text())
    loop2 = metrics["sequences"][test_dates[1]]
    assert table["rows"][1]["ours"]["lsg"]["translation_m"] == loop2["mean_translation_m"]
    assert table["rows"][0]["paper"]["lsg"] == {
        "translation_m": 9.07,
        "rotation_deg": 3.31,
        "source": "Table 3, Ours",
    }
    assert (root / train_dates[0] / "geoloc" / "centre_48").is_dir()  # prepared by reproduce


@pytest.mark.parametrize("case", ["a file", "read-only"])
def test_an_out_that_cannot_be_written_is_one_clear_error(
    standin: Path, tmp_path: Path, capsys, monkeypatch, case: str
) -> None:

    import geoloc.io.atomic as atomic

    out = tmp_path / "out"
    if case == "a file":
        out.write_text("results of last year")
    else:
        out.mkdir()
        deny_writes_in(monkeypatch, out)
        monkeypatch.setattr(atomic, "atomic_open", None)  # nothing may be written
    argv = ["reproduce", "7scenes", "--root", str(standin), "--out", str(out), "--tiny"]
    assert main([*argv, "--scenes", "chess", "--methods", "posenet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"geoloc reproduce: error: --out {out}: "), err
    assert len(err.strip().splitlines()) == 1
    if case == "a file":
        assert out.read_text() == "results of last year"
    else:
        assert not list(out.iterdir())
