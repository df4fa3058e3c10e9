"""Reports are drawn from the data they are handed: plots named as report.md shows them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geoloc.reporting import (
    SequenceErrors,
    plot_attention,
    plot_top_view,
    render_report,
    write_demo_report,
    write_evaluation_report,
)

PNG = b"\x89PNG\r\n\x1a\n"


def _summary(t: float) -> dict:
    return {
        "frames": 4,
        "median_translation_m": t,
        "median_rotation_deg": 2 * t,
        "mean_translation_m": 1.5 * t,
        "mean_rotation_deg": 3 * t,
        "recall": {"5cm_5deg": 0.25, "10cm_10deg": 0.5},
    }


def _sequence(seed: int, scale: float = 1.0) -> SequenceErrors:
    rng = np.random.default_rng(seed)
    truth = np.cumsum(rng.normal(size=(4, 3)), axis=0)
    return SequenceErrors(
        stamps=np.arange(4),
        predicted=truth + scale * rng.normal(size=(4, 3)),
        truth=truth,
        translation_m=scale * rng.random(4),
        rotation_deg=scale * rng.random(4),
    )


def _metrics(pgo: bool) -> dict:
    m = {
        **_summary(0.1),
        "sequences": {"seq-02": _summary(0.2), "seq-01": _summary(0.1)},
        "pgo": {"enabled": False},
        "run": {"dataset": "7scenes", "scene": "room", "model": "lsg", "variant": "full"},
    }
    if pgo:
        m["without_pgo"] = _summary(0.3)
        m["pgo"] = {
            "enabled": True,
            "alpha": 1.0,
            "model": "paper",
            "prior_weights": [1, 1],
            "edge_weights": [1, 1],
        }
    return m


def test_render_report_tables() -> None:
    text = render_report(_metrics(pgo=True), ["plots/cdf.png"])
    assert "- model: `lsg`" in text and "test-time PGO (eq. 4): on, alpha = 1" in text
    assert "| with PGO | 4 | 0.1000 | 0.200 | 0.1500 | 0.300 | 25.0% | 50.0% |" in text
    assert "| without PGO | 4 | 0.3000 |" in text
    # Sequences sorted by name; plots shown by their relative path.
    assert text.index("| seq-01 |") < text.index("| seq-02 |")
    assert text.endswith("![cdf](plots/cdf.png)\n")
    assert "test-time PGO (eq. 4): off" in render_report(_metrics(pgo=False), [])


def test_report_leads_with_warnings_and_says_what_was_trained_on() -> None:
    m = _metrics(pgo=True)
    m["pgo"].update(windows=14, converged_windows=3)
    m["run"]["trained_on"] = {"dataset": "tum", "scene": "office", "train_sequences": ["a", "b"]}
    m["warnings"] = ["PGO converged in 3 of 14 windows", "trained elsewhere"]
    text = render_report(m, [])
    assert text.startswith(
        "# geoloc evaluation\n\n> **Warning:** PGO converged in 3 of 14 windows\n"
        "> **Warning:** trained elsewhere\n\n"
    )
    assert "- trained on: `tum` scene `office` (a, b)" in text
    assert "; converged in 3 of 14 windows" in text


def test_evaluation_report_draws_what_it_is_handed(tmp_path: Path) -> None:
    sequences = {"seq-01": _sequence(0), "seq-02": _sequence(1)}
    path = write_evaluation_report(
        tmp_path,
        _metrics(pgo=True),
        sequences,
        without_pgo={n: _sequence(i + 5, 2.0) for i, n in enumerate(sequences)},
        figures=["attention/seq-01_frame000001.png"],
    )
    assert path == tmp_path / "report.md"
    shown = [
        line[line.index("(") + 1 : -1] for line in path.read_text().splitlines() if "![" in line
    ]
    assert shown == [
        "plots/trajectory_seq-01.png",
        "plots/errors_seq-01.png",
        "plots/trajectory_seq-02.png",
        "plots/errors_seq-02.png",
        "plots/cdf.png",
        "attention/seq-01_frame000001.png",
    ]
    for rel in shown[:-1]:
        assert (tmp_path / rel).read_bytes()[:8] == PNG
    assert sorted(p.name for p in tmp_path.rglob("*") if p.name.startswith(".")) == []


def test_evaluation_report_without_plots(tmp_path: Path) -> None:
    write_evaluation_report(tmp_path, _metrics(pgo=False), {"seq-01": _sequence(0)}, plots=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.md"]
    assert "## Plots" not in (tmp_path / "report.md").read_text()


def test_attention_figure(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    path = plot_attention(tmp_path / "a" / "f.png", rng.random((8, 10, 3)), rng.random((8, 10)))
    assert path.read_bytes()[:8] == PNG


def test_top_view_of_a_trajectory(tmp_path: Path) -> None:
    t = np.linspace(0, 1, 20)
    positions = np.stack([np.cos(t), np.full_like(t, 0.3), np.sin(t)], axis=1)  # y is "up"
    assert plot_top_view(tmp_path / "t.png", positions, "x").read_bytes()[:8] == PNG
    assert plot_top_view(tmp_path / "one.png", positions[:1]).read_bytes()[:8] == PNG


def test_demo_report_from_objects(tmp_path: Path) -> None:
    methods = ("lsg-full", "posenet")
    results = {
        m: {**_summary(t), "sequences": {"seq-03": _summary(t), "seq-04": _summary(2 * t)}}
        for m, t in zip(methods, (0.1, 0.4), strict=True)
    }
    sequences = {
        m: {"seq-03": _sequence(k), "seq-04": _sequence(k + 2)} for k, m in enumerate(methods)
    }
    subsets = {m: {"tours": _summary(0.1), "walks": None} for m in methods}
    summary = {
        "ratios": {"full_over_posenet": {"per_seed": [0.25], "mean": 0.25}},
        "rotation_ratios": {"full_over_posenet": {"per_seed": [0.75], "mean": 0.75}},
        "mean_ratios": {"full_over_posenet": {"per_seed": [0.5], "mean": 0.5}},
        "mean_rotation_ratios": {"full_over_posenet": {"per_seed": [0.6], "mean": 0.6}},
        "subset_ratios": {"tours": {"full_over_posenet": {"mean": 1.0}}, "walks": {}},
        "subset_rotation_ratios": {"tours": {"full_over_posenet": {"mean": 0.9}}, "walks": {}},
    }
    budget = dict.fromkeys(
        ("steps", "clips_per_step", "clip_frames", "backbone", "width", "shorter_side", "lr"), 1
    ) | dict.fromkeys(("beta", "gamma", "joint_beta", "joint_gamma"), 0.0)
    path = write_demo_report(
        tmp_path,
        results=results,
        sequences=sequences,
        subsets=subsets,
        summary=summary,
        subset_labels={"tours": "tour sequences", "walks": "look-alike walks"},
        ratio_methods={"full_over_posenet": ("lsg-full", "posenet")},
        showcase=["seq-04"],
        timings={"scene": {"render_s": 3.0}, "posenet": {"train_s": 60.0, "eval_s": 2.0}},
        scene_meta={
            "config": {"size": [64, 48], "frames": 4},
            "splits": {"train": ["seq-01"], "test": ["seq-03", "seq-04"]},
            "hard_cases": ["lookalike"],
        },
        plans={"seq-03": "tour", "seq-04": "walk"},
        budget=budget,
        seed=7,
        total_s=120.0,
    )
    text = path.read_text()
    assert "seed 7, 64x48, 1 train (0 look-alike walks), 0 val" in text
    assert "| median, tour sequences | median, look-alike walks |" in text
    assert (
        "| posenet | 0.400 m, 0.80° | 0.600 m, 1.20° | 0.100 m, 0.20° | n/a | 0.50 | 60 s | 2 s |"
        in text
    )
    assert "| method | seq-03 (tour) | seq-04 (walk) |" in text
    assert (
        "- `full_over_posenet` (lsg-full / posenet): translation 0.250, rotation 0.750; tour "
        "sequences 1.000 / 0.900; look-alike walks n/a (ratios of mean errors, all frames: "
        "0.500 / 0.600)"
    ) in text
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "cdf.png",
        "trajectories_seq-04.png",
    ]
    assert (tmp_path / "plots" / "trajectories_seq-04.png").read_bytes()[:8] == PNG
