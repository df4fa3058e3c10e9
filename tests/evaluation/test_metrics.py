"""metrics.json numbers equal evo's APE on the TUM files geoloc writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from evo.core import metrics as evo_metrics
from evo.tools import file_interface

from geoloc.evaluation.metrics import frame_errors, summarize
from geoloc.geometry import compose, logq_to_pose
from geoloc.io import read_tum, write_tum


def _trajectory(m: int, seed: int, noise: float):
    g = torch.Generator().manual_seed(seed)
    gt = logq_to_pose(torch.cumsum(torch.randn(m, 6, generator=g, dtype=torch.float64) * 0.1, 0))
    delta = logq_to_pose(torch.randn(m, 6, generator=g, dtype=torch.float64) * noise)
    return compose(gt, delta), gt


def test_metrics_equal_evo_ape(tmp_path: Path) -> None:
    errors, paths = {}, {}
    for name, m, seed in (("seq-03", 31, 0), ("seq-07", 18, 1)):
        pred, gt = _trajectory(m, seed, 0.2)
        stamps = torch.arange(m) * 3  # frame indices need not be contiguous
        pp_, gp = (
            write_tum(tmp_path / f"p_{name}.txt", stamps, pred, stamp_unit="frame"),
            write_tum(tmp_path / f"g_{name}.txt", stamps, gt, stamp_unit="frame"),
        )
        paths[name] = (gp, pp_)
        _, pred_back = read_tum(pp_, stamp_unit="frame")
        _, gt_back = read_tum(gp, stamp_unit="frame")
        errors[name] = frame_errors(pred_back, gt_back)
    result = summarize(errors)
    assert result["frames"] == 49
    t_all, r_all = [], []
    for name, (gp, pp_) in paths.items():
        ref = file_interface.read_tum_trajectory_file(str(gp))
        est = file_interface.read_tum_trajectory_file(str(pp_))
        for relation, key, store in (
            (evo_metrics.PoseRelation.translation_part, "translation_m", t_all),
            (evo_metrics.PoseRelation.rotation_angle_deg, "rotation_deg", r_all),
        ):
            ape = evo_metrics.APE(relation)
            ape.process_data((ref, est))
            store.append(ape.error)
            stats = ape.get_all_statistics()
            seq = result["sequences"][name]
            assert abs(stats["median"] - seq[f"median_{key}"]) < 1e-6
            assert abs(stats["mean"] - seq[f"mean_{key}"]) < 1e-6
    t_all, r_all = np.concatenate(t_all), np.concatenate(r_all)
    assert abs(np.median(t_all) - result["median_translation_m"]) < 1e-6
    assert abs(np.median(r_all) - result["median_rotation_deg"]) < 1e-6
    assert abs(t_all.mean() - result["mean_translation_m"]) < 1e-6
    assert abs(r_all.mean() - result["mean_rotation_deg"]) < 1e-6
    within = np.mean((t_all <= 0.05) & (r_all <= 5.0))
    assert abs(within - result["recall"]["5cm_5deg"]) < 1e-12
