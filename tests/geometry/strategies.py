"""Hypothesis strategies for poses, including the numerically hard corners."""

from __future__ import annotations

import math

import pypose as pp
import torch
from hypothesis import strategies as st

from geoloc.geometry import pose_from_translation_quaternion

coordinate = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
unit = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def quaternions(draw: st.DrawFn) -> torch.Tensor:
    """Unit quaternions [x, y, z, w] in float64: generic, near identity, near 180 degrees."""
    kind = draw(st.sampled_from(["generic", "near_identity", "near_half_turn", "exact"]))
    axis = torch.tensor([draw(unit), draw(unit), draw(unit)], dtype=torch.float64)
    if float(axis.norm()) < 1e-3:
        axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    axis = axis / axis.norm()
    if kind == "generic":
        half = draw(st.floats(0.0, math.pi))
    elif kind == "near_identity":
        half = draw(st.floats(0.0, 1e-6))
    elif kind == "near_half_turn":
        half = math.pi / 2 + draw(st.floats(-1e-6, 1e-6))
    else:
        half = draw(st.sampled_from([0.0, math.pi / 2, math.pi / 4]))
    q = torch.cat([axis * math.sin(half), torch.tensor([math.cos(half)], dtype=torch.float64)])
    return q / q.norm()


@st.composite
def poses(draw: st.DrawFn, dtype: torch.dtype = torch.float64) -> pp.LieTensor:
    t = torch.tensor([draw(coordinate), draw(coordinate), draw(coordinate)], dtype=torch.float64)
    return pose_from_translation_quaternion(t, draw(quaternions())).to(dtype)
