"""Reading back what ``scene.json`` says about a synthetic scene.

``scene.json`` (written by :func:`~geoloc.data.synth.synthesize_scene`) stores, under
``lookalike.views``, each sequence's runs ``[first, last]`` (inclusive frame numbers) of
frames that look into alcove ``"A"`` or ``"B"``. Evaluations use them to report errors on
exactly the ambiguous frames.

Which function to use: :func:`read_lookalike_frames`.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["read_lookalike_frames"]


def read_lookalike_frames(scene_dir: str | Path) -> dict[str, dict[str, list[int]]]:
    """``{sequence: {alcove: [frame numbers]}}`` of the frames that look into an alcove.

    Raises ``FileNotFoundError`` when ``scene_dir`` has no ``scene.json`` (not a synthetic
    scene) and ``ValueError`` naming the file when its content is not what the generator
    writes.
    """
    path = Path(scene_dir) / "scene.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no scene.json (not written by geoloc synth?)")
    try:
        views = json.loads(path.read_text(encoding="utf-8"))["lookalike"]["views"]
        return {
            seq: {
                name: [i for first, last in runs for i in range(int(first), int(last) + 1)]
                for name, runs in alcoves.items()
            }
            for seq, alcoves in views.items()
        }
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as err:
        raise ValueError(f"{path}: not a geoloc synth scene.json ({err!r})") from None
