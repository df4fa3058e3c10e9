import json

import numpy as np
import pytest

from geoloc.paper.demo import DEMO_METHODS, DemoBudget, ablation_summary, demo_config, run_demo
from geoloc.paper.demo.analysis import showcase_sequences, subset_summaries
from geoloc.reporting import SequenceErrors

TINY = DemoBudget(
    steps=2,
    clip_frames=3,
    clip_skip=1,
    clips_per_step=2,
    width=0.0625,
    shorter_side=32,
    fc_hidden=16,
    synth={
        "frames": 24,
        "size": (64, 48),
        "train_seqs": 2,
        "train_walks": 1,
        "test_seqs": 2,
        "test_walks": 1,
        "val_seqs": 1,
    },
)


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    lines = []
    results = run_demo(out, seed=3, budget=TINY, progress=False, log=lines.append)
    return out, results, lines


def test_every_method_is_trained_evaluated_and_reported(demo_out):
    out, results, lines = demo_out
    names = [m.name for m in DEMO_METHODS]
    assert list(results) == names
    on_disk = json.loads((out / "results.json").read_text())
    assert list(on_disk) == names
    for name in names:
        metrics = json.loads((out / "eval" / name / "metrics.json").read_text())
        assert on_disk[name]["median_translation_m"] == metrics["median_translation_m"]
        assert metrics["frames"] == 48  # every test frame once
    report = (out / "report.md").read_text()
    for name in names:
        assert f"| {name} |" in report
    assert "full_over_posenet" in report
    assert "seq-03 (tour)" in report and "seq-04 (walk)" in report
    subsets = json.loads((out / "subsets.json").read_text())
    assert list(subsets) == names
    for name in names:
        # the tour and the walk each hold one of the two test sequences
        assert subsets[name]["tours"]["frames"] == subsets[name]["walks"]["frames"] == 24
        sequences = results[name]["sequences"]
        assert subsets[name]["walks"]["median_translation_m"] == pytest.approx(
            sequences["seq-04"]["median_translation_m"]
        )
    assert (out / "plots" / "cdf.png").stat().st_size > 0
    trajectories = {p.name for p in (out / "plots").iterdir() if p.name.startswith("traj")}
    assert trajectories == {"trajectories_seq-03.png", "trajectories_seq-04.png"}
    assert any("report" in line for line in lines)


def test_pgo_only_for_full(demo_out):
    _, results, _ = demo_out
    assert "without_pgo" in results["lsg-full"]
    assert "without_pgo" not in results["lsg-full-nopgo"]
    assert results["lsg-full"]["without_pgo"]["median_translation_m"] == pytest.approx(
        results["lsg-full-nopgo"]["median_translation_m"]
    )


def test_same_budget_for_every_method():
    configs = {m.name: demo_config(m, TINY, seed=0) for m in DEMO_METHODS if m.trains}
    frames_per_step = {name: c.train.batch_size * c.data.steps for name, c in configs.items()}
    assert len(set(frames_per_step.values())) == 1
    assert len({c.train.max_steps for c in configs.values()}) == 1
    assert len({(c.loss.beta, c.loss.gamma) for c in configs.values()}) == 1
    assert len({(c.optim.lr, c.optim.schedule) for c in configs.values()}) == 1
    # Only L_joint (SeqRelocNet full) has its own initial weights.
    assert (configs["lsg-full"].loss.joint_beta, configs["lsg-full"].loss.joint_gamma) == (
        TINY.joint_beta,
        TINY.joint_gamma,
    )


def test_ablation_summary_ratios():
    a = {
        "lsg-full": {"median_translation_m": 1.0, "median_rotation_deg": 1.0},
        "posenet": {"median_translation_m": 2.0, "median_rotation_deg": 1.0},
    }
    b = {
        "lsg-full": {"median_translation_m": 1.0, "median_rotation_deg": 1.0},
        "posenet": {"median_translation_m": 4.0, "median_rotation_deg": 1.0},
    }
    a["lsg-full"]["mean_translation_m"], a["posenet"]["mean_translation_m"] = 3.0, 4.0
    b["lsg-full"]["mean_translation_m"], b["posenet"]["mean_translation_m"] = 1.0, 4.0
    a["lsg-full"]["median_rotation_deg"] = 3.0  # rotation stands beside translation
    for seed in (a, b):
        for m in seed.values():
            m["mean_rotation_deg"] = 2.0 * m["median_rotation_deg"]
    s = ablation_summary([a, b])
    assert s["rotation_ratios"]["full_over_posenet"]["per_seed"] == [3.0, 1.0]
    assert s["mean_rotation_ratios"]["full_over_posenet"]["mean"] == pytest.approx(2.0)
    assert s["methods"]["lsg-full"]["mean_rotation_deg"] == [6.0, 2.0]
    assert s["ratios"]["full_over_posenet"]["per_seed"] == [0.5, 0.25]
    assert s["mean_ratios"]["full_over_posenet"]["per_seed"] == [0.75, 0.25]
    assert s["ratios"]["full_over_posenet"]["mean"] == pytest.approx(0.375)
    assert "full_over_basic" not in s["ratios"]
    subsets = [
        {"lsg-full": {"walks": a["lsg-full"], "tours": None}, "posenet": {"walks": a["posenet"]}},
        {"lsg-full": {"walks": None}, "posenet": {"walks": b["posenet"]}},
    ]
    s = ablation_summary([a, b], subsets)
    assert s["subset_ratios"]["walks"]["full_over_posenet"]["per_seed"] == [0.5]
    assert s["subset_ratios"]["tours"] == {} and s["subset_ratios"]["lookalike_frames"] == {}
    assert s["subset_rotation_ratios"]["walks"]["full_over_posenet"]["per_seed"] == [3.0]


def _frames(t_err: list[float]) -> SequenceErrors:
    m = len(t_err)
    return SequenceErrors(
        stamps=np.arange(m),
        predicted=np.zeros((m, 3)),
        truth=np.zeros((m, 3)),
        translation_m=np.asarray(t_err, dtype=float),
        rotation_deg=np.zeros(m),
    )


def test_subset_summaries_and_showcase():
    sequences = {"seq-01": _frames([1, 2, 3, 4]), "seq-02": _frames([10, 20, 30, 40])}
    lookalike = {"seq-02": {"left": [0, 1], "right": [1, 3]}}
    plans = {"seq-01": "tour", "seq-02": "walk"}
    s = subset_summaries(sequences, lookalike, plans)
    assert s["tours"]["median_translation_m"] == 2.5 and s["walks"]["frames"] == 4
    assert s["lookalike_frames"]["frames"] == 3  # frame 1 counts once
    assert s["lookalike_frames"]["median_translation_m"] == 20
    assert subset_summaries({"seq-01": sequences["seq-01"]}, lookalike, plans)["walks"] is None
    plans["seq-03"] = "walk"
    assert showcase_sequences(["seq-03", "seq-02", "seq-01"], lookalike, plans) == [
        "seq-01",
        "seq-02",
    ]


def test_uncertainty_methods_report_calibration_on_the_subsets(tmp_path):
    from geoloc.paper.demo import UNCERTAINTY_METHODS

    methods = (DEMO_METHODS[0], *UNCERTAINTY_METHODS)
    results = run_demo(tmp_path, seed=3, budget=TINY, methods=methods, progress=False, log=print)
    assert "uncertainty" in results["posenet-unc"] and "uncertainty" not in results["posenet"]
    assert "uncertainty" in results["lsg-full-unc-nopgo"]
    assert results["lsg-full-unc"]["pgo"]["enabled"] is True
    subsets = json.loads((tmp_path / "subsets.json").read_text())
    frames = subsets["posenet-unc"]["lookalike_frames"]
    if frames is not None:  # the tiny scene may glance into no alcove
        curve = frames["uncertainty"]["translation"]["sparsification"]["curve"]
        assert len(curve) == 10
    assert "uncertainty" not in (subsets["posenet"]["tours"] or {})
    summary = ablation_summary([results], [subsets])
    assert {"unc_over_posenet", "unc_pgo_over_nopgo"} <= set(summary["ratios"])
    report = (tmp_path / "report.md").read_text()
    assert "## Per-frame uncertainty" in report and "| posenet-unc |" in report
    assert "| posenet |" not in report.split("## Per-frame uncertainty")[1]


def test_map_rows_refine_posenet_and_fuse_lsg_full(demo_out):
    out, results, _ = demo_out
    assert (out / "map" / "manifest.json").is_file()
    plain = results["posenet+map"]["refinement"]
    fused = results["lsg-full+map"]["refinement"]
    assert plain["fusion"] is False and fused["fusion"] is True
    assert plain["frames"] == fused["frames"] == 48
    # the rows refine the demo's own runs' predictions (before refinement: the plain rows)
    assert results["posenet+map"]["without_map"]["median_translation_m"] == pytest.approx(
        results["posenet"]["median_translation_m"]
    )
    assert results["lsg-full+map"]["without_map"]["median_translation_m"] == pytest.approx(
        results["lsg-full"]["median_translation_m"]
    )
    report = (out / "report.md").read_text()
    assert "## Refinement against the scene's map" in report
    assert "What the sequence model adds is where the refinement starts" in report
