"""Every script in benchmarks/ runs in its ``--smoke`` mode, so that none of them rots.

Each script runs as a user runs it (``python benchmarks/NAME.py --smoke``, from the
repository root) in a process of its own. It must exit with 0 and print, as the last line of
its standard output, one JSON object holding the keys listed for it in :data:`PROMISED`, with
``"smoke": true``. :data:`PROMISED` is the one list of the scripts and their keys: a script in
benchmarks/ that it does not name fails here until it has a smoke mode and an entry.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# benchmarks/_NAME.py are helpers the scripts share, not scripts
SCRIPTS = sorted(p for p in (REPO / "benchmarks").glob("*.py") if not p.name.startswith("_"))

PROMISED: dict[str, set[str]] = {
    "data_throughput": {
        "benchmark",
        "frames_per_s_per_worker",
        "frames_per_s_2_workers",
        "cached_over_uncached",
        "cached_over_uncached_2_workers",
        "device_transform_frames_per_s",
        "gpu_training_step_frames_per_s",
        "prepare_s_per_frame",
        "statistics_s_per_frame",
    },
    # what benchmarks/train_throughput.py reads of each demo_step.py process
    "demo_step": {
        "frames_per_step",
        "frames_per_s",
        "data_wait_share",
        "gflop_per_frame",
        "gflop_per_s",
        "matmul_gflop_per_s",
        "fraction_of_peak",
        "setup_s",
        "losses",
        "threads",
    },
    "device_agreement": {
        "benchmark",
        "devices",
        "steps",
        "max_rel_diff",
        "rel_diff_at_step",
        "loss_first",
        "loss_last",
        "curves",
    },
    "localize": {
        "benchmark",
        "offline_frames_per_s",
        "stream_carried",
        "stream_over_offline",
        "window_over_offline",
        "pgo_stream_over_offline",
        "trunk_batch1_over_batched",
        "gflop_per_frame",
        "memory",
        "bars_hold",
        "config",
    },
    "model_throughput": {
        "benchmark",
        "lsg_frames_per_s",
        "posenet_frames_per_s",
        "lsg_over_posenet",
        "lsg_over_posenet_flops",
        "fraction_of_matmul_peak",
        "matmul_gflop_per_s",
        "config",
    },
    "pgo_vs_gtsam": {
        "benchmark",
        "windows_speedup",
        "chain_speedup",
        "windows_speedup_2_threads",
        "robust_huber_speedup",
        "robust_cauchy_speedup",
        "max_rel_cost_gap",
        "max_pose_gap",
        "fused_compile_s",
        "png",
    },
    "synth_speed": {
        "benchmark",
        "frames_per_s",
        "render_frames_per_s",
        "render_write_serial_frames_per_s",
        "write_overhead_ratio",
        "scene_build_s",
    },
    "train_throughput": {
        "benchmark",
        "device",
        "demo",
        "frames_per_s",
        "demo_step_fraction_of_peak",
        "demo_train_estimate_s",
        "paper",
        "train",
        "bf16_over_fp32",
        "inference_bf16",
    },
    "refine": {
        "benchmark",
        "lsg_full_map_median_m",
        "lsg_full_map_recall_5cm_5deg",
        "refine_ms_per_frame",
        "ms_per_frame",
        "map_bytes_per_frame",
        "methods",
    },
}
"""Per script (file name without ``.py``): the keys its last line promises, besides
``"smoke"``."""

RUN_ELSEWHERE = {"refine": "tests/mapping/test_benchmark.py"}
"""Scripts whose smoke run a test next to their library checks in detail (and against
:data:`PROMISED`), so that it does not run twice."""

NEEDS = {"pgo_vs_gtsam": "gtsam"}
"""Scripts that import a package outside geoloc's own dependencies (the test extra's)."""

TIMEOUT_S = 600  # wall clock: a smoke run takes seconds of CPU, far longer on a busy machine


def test_promised_names_only_scripts_that_exist() -> None:
    stale = sorted(set(PROMISED) - {p.stem for p in SCRIPTS})
    assert not stale, f"PROMISED lists {stale}, which benchmarks/ no longer holds"


@pytest.mark.parametrize("name", sorted(RUN_ELSEWHERE))
def test_smoke_runs_elsewhere_are_real(name: str) -> None:
    test = REPO / RUN_ELSEWHERE[name]
    assert name in PROMISED, f"{name} runs in {test.name} but PROMISED has no keys for it"
    text = test.read_text()
    assert f"{name}.py" in text and "--smoke" in text and "PROMISED" in text, (
        f"{RUN_ELSEWHERE[name]} does not run benchmarks/{name}.py --smoke against PROMISED"
    )


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_smoke_run_prints_its_promised_json(script: Path, tmp_path: Path) -> None:
    name = script.stem
    if name in RUN_ELSEWHERE:
        pytest.skip(f"run with --smoke by {RUN_ELSEWHERE[name]}")
    if name not in PROMISED:
        pytest.fail(
            f"benchmarks/{script.name} is not in PROMISED of {Path(__file__).name}: give it "
            "a --smoke mode (the same code path at tiny sizes, seconds) and list its JSON keys"
        )
    if name in NEEDS:
        pytest.importorskip(NEEDS[name])
    # the scripts' temporary folders (rendered scenes, pgo_vs_gtsam's PNG) go to tmp_path
    env = {**os.environ, "PYTHONPATH": str(REPO), "TMPDIR": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, str(script.relative_to(REPO)), "--smoke"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert done.returncode == 0, (
        f"{script.name} --smoke exited with {done.returncode}:\n" + (done.stderr[-3000:])
    )
    lines = done.stdout.strip().splitlines()
    assert lines, f"{script.name} --smoke printed nothing"
    try:
        result = json.loads(lines[-1])
    except json.JSONDecodeError as err:
        pytest.fail(f"{script.name} --smoke: the last line is not JSON ({err}): {lines[-1]!r}")
    assert isinstance(result, dict), f"{script.name}: the last line is not an object"
    missing = sorted(PROMISED[name] - set(result))
    assert not missing, f"{script.name} --smoke: no {missing} in {sorted(result)}"
    assert result.get("smoke") is True, f"{script.name}: the JSON does not say it was a smoke run"
    assert result.get("benchmark", name) == name, f"{script.name}: named {result['benchmark']!r}"
