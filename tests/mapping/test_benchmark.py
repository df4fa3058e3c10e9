"""benchmarks/refine.py runs end to end in ``--smoke`` mode (the default mode's code path at
tiny sizes) and ends with the JSON line its docstring promises."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import pytest

from tests.test_benchmarks import PROMISED

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "refine.py"


@pytest.mark.slow
def test_smoke_run_prints_the_figures(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), "--smoke", "--out", str(tmp_path)])
    runpy.run_path(str(SCRIPT), run_name="__main__")
    lines = capsys.readouterr().out.strip().splitlines()
    out = json.loads(lines[-1])
    assert PROMISED["refine"] <= set(out) and out["smoke"] is True
    methods = out["methods"]
    assert set(methods) == {
        "posenet",
        "posenet+map",
        "lsg-full",
        "lsg-full+map",
        "lsg-full+map+fusion",
    }
    for name, m in methods.items():
        assert m["frames"] == 24, name  # the smoke scene's one test sequence, every frame
        assert set(m["recall"]) == {"5cm_5deg", "10cm_10deg"}
    assert out["lsg_full_map_median_m"] == methods["lsg-full+map"]["median_translation_m"]
    assert out["lsg_full_map_recall_5cm_5deg"] == methods["lsg-full+map"]["recall"]["5cm_5deg"]
    stages = out["ms_per_frame"]
    assert out["refine_ms_per_frame"] == pytest.approx(
        sum(stages[s] for s in ("features", "retrieval", "matching", "pnp"))
    )
    assert out["refine_ms_per_frame"] > 0 and out["map_bytes_per_frame"] > 0
    refinement = methods["lsg-full+map"]["refinement"]
    assert refinement["frames"] == 24
    assert refinement["refined"] + sum(refinement["reasons"].values()) == 24
    assert out["lsg_full_fused_median_m"] == methods["lsg-full+map+fusion"]["median_translation_m"]
    assert set(methods["lsg-full+map+fusion"]["ms_per_frame"]) == {"network_vo", "fusion"}
    assert out["settings"]["smoke"] is True
    assert (tmp_path / "eval" / "lsg-full" / "predictions").is_dir()


@pytest.mark.slow
def test_noisy_priors_are_the_ground_truth_moved_as_asked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [str(SCRIPT), "--smoke", "--noisy-priors", "0.1", "3", "--out", str(tmp_path)]
    monkeypatch.setattr(sys, "argv", argv)
    runpy.run_path(str(SCRIPT), run_name="__main__")
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["methods"]) == {"noisy", "noisy+map"}
    noisy = out["methods"]["noisy"]
    assert noisy["median_translation_m"] == pytest.approx(0.1, abs=1e-9)
    assert noisy["median_rotation_deg"] == pytest.approx(3.0, abs=1e-6)
    assert out["lsg_full_map_median_m"] is None and out["lsg_full_fused_median_m"] is None
    assert out["methods"]["noisy+map"]["refinement"]["frames"] == noisy["frames"] == 24
    assert not (tmp_path / "runs").exists()  # nothing trained
