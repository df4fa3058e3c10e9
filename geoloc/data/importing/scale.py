"""The metric scale of a capture: given, or from known distances between camera centres.

COLMAP models and many phone captures have an arbitrary scale. The scale ``s`` is in metres
per model unit; an imported scene's translations are ``s t``. Without one, the scene stays in
"model units" and every error reported on it says so.

A ``KNOWN.txt`` file (``--scale-from``) holds lines ``NAME_A NAME_B METRES``: two frames (by
their source names, as in the model) and the distance between their camera centres in metres,
measured on site (a tape between two camera positions) or from a known baseline (a rig).
``#`` starts a comment line. With several lines the scale is the least-squares fit
``s = sum(d_m d_u) / sum(d_u^2)`` over the pairs (model distance ``d_u``, metres ``d_m``), which
weighs the longer, better-measured baselines more; each pair's own ratio ``d_m / d_u`` and the
largest relative deviation from ``s`` are recorded beside it, so an inconsistent measurement
shows.

Which function to use: :func:`scale_from_known_distances`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from geoloc.io import FormatError
from geoloc.io.text import finite_number, numbered_lines

__all__ = ["scale_from_known_distances"]


def scale_from_known_distances(
    path: Path, centres: dict[str, torch.Tensor]
) -> tuple[float, dict[str, Any]]:
    """``(metres per model unit, record)`` from ``path``; ``centres`` maps names to ``(3,)``."""
    pairs: list[dict[str, Any]] = []
    for n, line in numbered_lines(path):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != 3:
            raise FormatError(path, f"expected 'NAME_A NAME_B METRES', got {len(fields)} fields", n)
        a, b, metres_text = fields
        for name in (a, b):
            if name not in centres:
                raise FormatError(path, f"{name} is not a posed frame of the capture", n)
        try:
            metres = finite_number(metres_text, "distance")
        except ValueError as err:
            raise FormatError(path, str(err), n) from None
        if metres <= 0:
            raise FormatError(path, f"distance {metres_text} must be positive and finite", n)
        units = float(torch.linalg.vector_norm(centres[a] - centres[b]))
        if units <= 1e-12:
            raise FormatError(path, f"{a} and {b} are at the same place in the model", n)
        pairs.append({"a": a, "b": b, "metres": metres, "model_units": units, "line": n})
    if not pairs:
        raise FormatError(path, "no distances (expected lines 'NAME_A NAME_B METRES')")
    scale = sum(p["metres"] * p["model_units"] for p in pairs) / sum(
        p["model_units"] ** 2 for p in pairs
    )
    for p in pairs:
        p["ratio"] = p["metres"] / p["model_units"]
    deviation = max(abs(p["ratio"] / scale - 1) for p in pairs)
    return scale, {"file": str(path), "pairs": pairs, "max_relative_deviation": deviation}
