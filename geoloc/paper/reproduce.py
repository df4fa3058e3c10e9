"""``geoloc reproduce``: from a dataset folder to the paper's table, one scene and method at a time.

For a benchmark (``7scenes``, ``cambridge``, ``robotcar``) and each of its scenes
(:data:`BENCHMARKS`; ``scenes=`` narrows them) and methods (``posenet``, ``mapnet``, ``lsg``;
``methods=`` narrows them), in that order:

1. prepare the scene once: RobotCar's traverses (``geoloc prepare robotcar``), then the frame
   cache at the config's shorter side (:func:`geoloc.data.prepare_frames`); both resume;
2. train with the paper's setting, ``configs/<benchmark>_<method>.yaml`` (every training
   sequence, 200 epochs, no validation: ``data.validation: split``) into
   ``OUT/runs/<scene>/<method>``;
3. evaluate on the test sequences (the run's ``last.pt``; SeqRelocNet with test-time PGO)
   into ``OUT/eval/<scene>/<method>``;
4. write ``OUT/done/<scene>/<method>.json`` (atomically): the marker that this unit is done,
   with its metrics and timings.

It resumes: a unit with a marker is not run again; a unit whose run folder holds a
``last.pt`` continues it exactly as ``geoloc train --resume`` does (then evaluates); any
other starts afresh. ``OUT/reproduce.json`` records what ``OUT`` reproduces (benchmark, root,
tiny); another benchmark, root or mode into the same ``OUT`` is refused. After every unit,
``OUT/table.json`` and ``OUT/table.md`` are rewritten from the markers: our errors beside the
paper's published figures (:mod:`geoloc.paper.tables`; medians for 7-Scenes and
Cambridge, means for RobotCar, as the paper reports them), per scene (7-Scenes, Cambridge) or
test traverse (RobotCar), with the average over the rows when every row is there.

``tiny=True`` trains configs/tiny.yaml-sized networks for a few steps instead (a smoke test
of the whole path on a synthetic stand-in, not comparable to the paper; the table says so).

Which function to use: :func:`reproduce` (``geoloc reproduce`` calls it).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import geoloc
from geoloc.data import open_scene, prepare_frames, prepare_robotcar
from geoloc.data.robotcar import FULL_TESTS, LOOP_TESTS, ROBOTCAR_SPLITS
from geoloc.evaluation.evaluator import evaluate
from geoloc.io import ensure_writable_folder, write_json
from geoloc.paper.tables import ROWS, STATISTIC, paper_figure
from geoloc.reporting import write_reproduce_table
from geoloc.runtime.config import MODEL_NAMES, Config, ConfigError, load_config, merge_overrides
from geoloc.training.loop import train

__all__ = ["BENCHMARKS", "TINY", "Benchmark", "reproduce"]


@dataclass(frozen=True)
class Benchmark:
    """A benchmark: its dataset loader name and its scenes, in the paper's order."""

    dataset: str
    scenes: tuple[str, ...]


BENCHMARKS: dict[str, Benchmark] = {
    "7scenes": Benchmark(
        "7scenes", ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs")
    ),
    "cambridge": Benchmark(
        "cambridge", ("KingsCollege", "OldHospital", "ShopFacade", "StMarysChurch")
    ),
    "robotcar": Benchmark("robotcar", ("loop", "full")),
}

#: ``tiny=True``: what replaces the paper's setting in every method's config
TINY: dict[str, Any] = {
    "model": {
        "backbone": "resnet18",
        "width": 0.0625,
        "weights": "random",
        "options": {"fc_hidden": 64},
    },
    "data": {"skip": 1, "shorter_side": 120, "num_workers": 0},
    "train": {"batch_size": 2, "max_steps": 6, "checkpoint_every": 3, "log_every": 1},
    "pgo": {"max_iterations": 20},
    "eval": {"batch_size": 4},
}

_ROBOTCAR_LABELS = {date: label for label, date in {**LOOP_TESTS, **FULL_TESTS}.items()}


def _configs_dir(configs: str | os.PathLike | None) -> Path:
    folder = (
        Path(configs)
        if configs is not None
        else Path(geoloc.__file__).resolve().parents[1] / "configs"
    )
    if not folder.is_dir():
        raise FileNotFoundError(
            f"--configs {folder}: no such folder (the repository's configs/; pass its path)"
        )
    return folder


def _config(
    folder: Path, benchmark: str, method: str, tiny: bool, overrides: dict[str, Any] | None
) -> Config:
    path = folder / f"{benchmark}_{method}.yaml"
    extra: dict[str, Any] = {}
    if tiny:
        extra = merge_overrides(TINY, {"data": {"steps": 1 if method == "posenet" else 3}})
    if overrides:
        extra = merge_overrides(extra, overrides)
    cfg = load_config(path, extra or None)
    if cfg.model.name != method:
        raise ConfigError(f"{path}: model.name is {cfg.model.name!r}, expected {method!r}")
    return cfg


def _check_out(out: Path, record: dict[str, Any]) -> None:
    """Refuse to mix two reproductions in one folder; record this one."""
    path = out / "reproduce.json"
    if path.is_file():
        saved = json.loads(path.read_text())
        diff = {k: (saved.get(k), v) for k, v in record.items() if saved.get(k) != v}
        if diff:
            detail = ", ".join(f"{k}: {a!r} there, {b!r} now" for k, (a, b) in diff.items())
            raise ValueError(
                f"--out {out} holds another reproduction ({detail}); use another --out"
            )
    write_json(path, record)


def _prepare(benchmark: str, bench: Benchmark, root: Path, scene: str, cfg: Config) -> None:
    """RobotCar's traverses of ``scene``, then (unless ``data.frame_cache`` is off) its frames."""
    options = cfg.data.scene_options
    if benchmark == "robotcar":
        train_dates, test_dates = ROBOTCAR_SPLITS[scene]
        prepare_robotcar(root, [*train_dates, *test_dates], size=int(options.get("size", 256)))
    if cfg.data.frame_cache != "off":
        scene_ = open_scene(bench.dataset, root, scene, **options)
        prepare_frames(scene_, size=cfg.data.shorter_side)


def _unit(
    cfg: Config,
    bench: Benchmark,
    root: Path,
    scene: str,
    method: str,
    out: Path,
    *,
    plots: bool,
    progress: bool,
    log: Callable[[str], None],
) -> dict[str, Any]:
    """Train (or resume) and evaluate one scene and method; its marker's content."""
    run, ev = out / "runs" / scene / method, out / "eval" / scene / method
    resume = (run / "last.pt").is_file()
    log(f"[reproduce] {scene} {method}: {'resuming' if resume else 'training'} into {run}")
    t0 = time.perf_counter()
    result = train(
        cfg,
        dataset=bench.dataset,
        root=root,
        scene=scene,
        out=run,
        resume=resume,
        progress=progress,
    )
    train_s = time.perf_counter() - t0
    log(f"[reproduce] {scene} {method}: evaluating into {ev}")
    t0 = time.perf_counter()
    metrics = evaluate(
        dataset=bench.dataset, root=root, scene=scene, out=ev, run=run, plots=plots
    ).metrics
    return {
        "scene": scene,
        "method": method,
        "steps": result.step,
        "resumed": resume,
        "train_s": round(train_s, 1),
        "eval_s": round(time.perf_counter() - t0, 1),
        "run": str(run),
        "eval": str(ev),
        "metrics": {k: v for k, v in metrics.items() if k not in ("pgo_sweep",)},
    }


def _rows(benchmark: str, done: dict[tuple[str, str], dict[str, Any]]) -> list[dict[str, Any]]:
    """Table rows: per scene (or RobotCar test traverse), each method's errors and the paper's."""
    stat = STATISTIC[benchmark]
    keys = (f"{stat}_translation_m", f"{stat}_rotation_deg")
    cells: dict[str, dict[str, Any]] = {}
    for (scene, method), unit in done.items():
        m = unit["metrics"]
        parts = (
            {_ROBOTCAR_LABELS.get(s, s): v for s, v in m["sequences"].items()}
            if benchmark == "robotcar"
            else {scene: m}
        )
        for row, values in parts.items():
            cells.setdefault(row, {})[method] = {
                "translation_m": values[keys[0]],
                "rotation_deg": values[keys[1]],
            }
    order = [r for r in ROWS[benchmark] if r != "average"]
    rows = sorted(cells, key=lambda r: (order.index(r) if r in order else len(order), r))
    table = [{"row": r, "ours": cells[r], "paper": _paper(benchmark, r)} for r in rows]
    methods = {m for per in cells.values() for m in per}
    complete = order and set(order) <= set(cells) and all(set(cells[r]) == methods for r in order)
    if complete:
        mean = {
            m: {
                k: sum(cells[r][m][k] for r in order) / len(order)
                for k in ("translation_m", "rotation_deg")
            }
            for m in methods
        }
        table.append({"row": "average", "ours": mean, "paper": _paper(benchmark, "average")})
    return table


def _paper(benchmark: str, row: str) -> dict[str, Any]:
    out = {}
    for method in MODEL_NAMES:
        found = paper_figure(benchmark, method, row)
        if found is not None:
            source, fig = found
            out[method] = {
                "translation_m": fig.translation_m,
                "rotation_deg": fig.rotation_deg,
                "source": source,
            }
    return out


def _table(benchmark: str, out: Path, tiny: bool, methods: list[str]) -> dict[str, Any]:
    done = {}
    for marker in sorted((out / "done").glob("*/*.json")):
        unit = json.loads(marker.read_text())
        done[(unit["scene"], unit["method"])] = unit
    table = {
        "benchmark": benchmark,
        "statistic": STATISTIC[benchmark],
        "tiny": tiny,
        "methods": [m for m in MODEL_NAMES if m in methods or any(k[1] == m for k in done)],
        "rows": _rows(benchmark, done),
        "units": {
            f"{s}/{m}": {k: u[k] for k in ("steps", "train_s", "eval_s")}
            for (s, m), u in done.items()
        },
    }
    write_json(out / "table.json", table)
    write_reproduce_table(out / "table.md", table)
    return table


def reproduce(
    benchmark: str,
    root: str | os.PathLike,
    out: str | os.PathLike,
    *,
    scenes: list[str] | None = None,
    methods: list[str] | None = None,
    tiny: bool = False,
    configs: str | os.PathLike | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train and evaluate every scene and method of ``benchmark``; returns ``table.json``'s content.

    ``overrides`` (a nested dict of config keys) applies over every method's config, after
    ``tiny``'s; it is recorded in ``OUT/reproduce.json``.
    """
    if benchmark not in BENCHMARKS:
        raise ValueError(f"benchmark: expected one of {', '.join(BENCHMARKS)}, got {benchmark!r}")
    bench = BENCHMARKS[benchmark]
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise FileNotFoundError(f"--root {root}: no such folder")
    methods = list(methods or MODEL_NAMES)
    unknown = [m for m in methods if m not in MODEL_NAMES]
    if unknown or not methods:
        raise ValueError(
            f"--methods: expected some of {', '.join(MODEL_NAMES)}, got {unknown or methods}"
        )
    scenes = list(scenes or bench.scenes)
    if benchmark == "robotcar":
        bad = [s for s in scenes if s not in ROBOTCAR_SPLITS]
        if bad:
            raise ValueError(
                f"--scenes: RobotCar scenes are {', '.join(ROBOTCAR_SPLITS)}, got {bad}"
            )
    folder = _configs_dir(configs)
    cfgs = {m: _config(folder, benchmark, m, tiny, overrides) for m in methods}
    for scene in scenes:  # a misspelt scene fails before anything trains
        open_scene(bench.dataset, root, scene)
    ensure_writable_folder(out, "--out")  # a file or a read-only folder: one clear error
    _check_out(
        out,
        {
            "benchmark": benchmark,
            "root": str(root.resolve()),
            "tiny": tiny,
            "overrides": overrides or {},
        },
    )
    table: dict[str, Any] = {}
    for scene in scenes:
        prepared: set[str] = set()
        for method in methods:
            marker = out / "done" / scene / f"{method}.json"
            if marker.is_file():
                log(f"[reproduce] {scene} {method}: done ({marker})")
                continue
            cfg = cfgs[method]
            d = cfg.data
            key = f"{d.shorter_side} {d.frame_cache != 'off'} {sorted(d.scene_options.items())}"
            if key not in prepared:
                log(f"[reproduce] {scene}: preparing it (frames at shorter side {d.shorter_side})")
                _prepare(benchmark, bench, root, scene, cfg)
                prepared.add(key)
            unit = _unit(
                cfg, bench, root, scene, method, out, plots=not tiny, progress=progress, log=log
            )
            write_json(marker, unit)
            table = _table(benchmark, out, tiny, methods)
    return table or _table(benchmark, out, tiny, methods)
