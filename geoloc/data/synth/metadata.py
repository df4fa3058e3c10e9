"""Reading back what ``scene.json`` says about a synthetic scene.

``scene.json`` (written by :func:`~geoloc.data.synth.synthesize_scene`) stores, under
``lookalike.views``, each sequence's runs ``[first, last]`` (inclusive frame numbers) of
frames that look into alcove ``"A"`` or ``"B"``, and under ``plans`` each sequence's path
plan (``"tour"`` or ``"walk"``). Evaluations use them to report errors on exactly the
ambiguous frames and on the look-alike walks.

Which function to use: :func:`read_lookalike_frames`, :func:`read_sequence_plans`.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["read_lookalike_frames", "read_sequence_plans"]


def _scene_json(scene_dir: str | Path) -> tuple[Path, dict]:
    path = Path(scene_dir) / "scene.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no scene.json (not written by geoloc synth?)")
    try:
        return path, json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not a geoloc synth scene.json ({err!r})") from None


def read_sequence_plans(scene_dir: str | Path) -> dict[str, str]:
    """``{sequence: "tour" | "walk"}``; the same errors as :func:`read_lookalike_frames`.

    Scenes written before walks existed have no ``plans``: all their sequences are tours.
    """
    path, meta = _scene_json(scene_dir)
    try:
        views = meta["lookalike"]["views"]
        plans = meta.get("plans", dict.fromkeys(views, "tour"))
        if not isinstance(plans, dict) or set(plans.values()) - {"tour", "walk"}:
            raise ValueError(f"plans: {plans!r}")
        return {str(seq): plans[seq] for seq in views}
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise ValueError(f"{path}: not a geoloc synth scene.json ({err!r})") from None


def read_lookalike_frames(scene_dir: str | Path) -> dict[str, dict[str, list[int]]]:
    """``{sequence: {alcove: [frame numbers]}}`` of the frames that look into an alcove.

    Raises ``FileNotFoundError`` when ``scene_dir`` has no ``scene.json`` (not a synthetic
    scene) and ``ValueError`` naming the file when its content is not what the generator
    writes.
    """
    path, meta = _scene_json(scene_dir)
    try:
        views = meta["lookalike"]["views"]
        return {
            seq: {
                name: [i for first, last in runs for i in range(int(first), int(last) + 1)]
                for name, runs in alcoves.items()
            }
            for seq, alcoves in views.items()
        }
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise ValueError(f"{path}: not a geoloc synth scene.json ({err!r})") from None
