"""Handheld-like camera paths through the synthetic room, as camera-to-world SE3 poses.

A path is planned as keyframes (position, yaw, pitch) at integer frame times, by one of two
plans (:meth:`SynthConfig.plan <geoloc.data.synth.config.SynthConfig.plan>`):

- a *tour* of points of interest (posters, bricks, stairs, the flat wall, furniture) in
  random order, with one glance into each look-alike alcove in every round;
- a *look-alike walk* along the far wall: glance after glance into either alcove (the same
  one again or the other, at random), now and then a look at a point of interest by the
  far wall in between.

A glance comes in from one side, looks straight into the alcove from a standard spot for
``lookalike_dwell`` frames and turns away quickly to a random side. Keyframe times follow from the configured step and turn rates. Keyframes are
joined by monotone cubic (Fritsch-Carlson) interpolation per coordinate: C1, at rest where
a coordinate turns back or holds, and never outside the box spanned by two consecutive
keyframes, so the camera never leaves :data:`~geoloc.data.synth.scene.FREE_LO` ..
``FREE_HI``. A small smooth shake (a few random sinusoids per degree of freedom) is added
on top.

Orientation: yaw about the world up axis (0 = looking along +z; positive turns towards
+x), pitch up, roll about the optical axis. The pose is built with geoloc.geometry as
``T(t) Ry(yaw) R0 Rx(pitch) Rz(roll)``, ``R0`` turning the camera frame (x right, y down,
z forward) into the world frame (y up) while looking along +z (+x is then on the left).

Which function to use: :func:`camera_path`.
"""

from __future__ import annotations

import math

import numpy as np
import pypose as pp
import torch

from geoloc.data.synth.config import SynthConfig
from geoloc.data.synth.scene import ALCOVE_CENTRES_X, FREE_HI, FREE_LO, alcove_point
from geoloc.geometry import compose, logq_to_pose

__all__ = [
    "ALCOVE_VIEW_LOCAL",
    "FILE_FROM_SCENE",
    "camera_path",
    "look_angles",
    "pose_from_angles",
]

FILE_FROM_SCENE = logq_to_pose(
    torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2], dtype=torch.float64)
)
"""The world frame of the written files from the scene's (y up) frame: a half turn about z.

In the files the world is ``x, z`` horizontal and ``y`` down, so a level camera looking
along ``+z`` has the identity rotation, as in 7-Scenes (whose world is the first camera's
frame). In the scene's own frame every level camera is a half turn from the identity, where
``w = 0`` and the log quaternion that networks regress flips sign from frame to frame.
"""

ALCOVE_VIEW_LOCAL = np.array([0.0, 1.45, -2.0])
"""The standard spot in front of an alcove (alcove coordinates) from which it is looked into."""
_ALCOVE_LOOK_LOCAL = np.array([0.0, 1.2, 0.0])
_MIN_GAP = 4.0  # frames between keyframes, at least

# Points of interest: (look-at point, lower and upper corner of where to stand).
_POIS = {
    "bricks": ((0.0, 1.3, 3.0), (1.6, 1.2, 1.6), (3.5, 1.7, 4.3)),
    "stairs": ((7.5, 0.8, 1.9), (4.5, 1.2, 1.5), (6.3, 1.7, 3.2)),
    "poster-x8": ((8.0, 1.55, 4.05), (4.5, 1.2, 3.2), (6.4, 1.7, 4.4)),
    "flat-wall-z0": ((3.5, 1.3, 0.0), (2.0, 1.2, 2.8), (5.5, 1.7, 4.3)),
    "table": ((3.5, 0.75, 0.6), (2.5, 1.3, 2.0), (4.5, 1.8, 3.0)),
    "poster-z6": ((4.0, 1.6, 6.0), (3.4, 1.2, 3.2), (4.6, 1.7, 4.4)),
    "cabinet": ((0.8, 1.0, 5.25), (1.6, 1.2, 3.4), (3.0, 1.7, 4.3)),
    "pillar": ((7.2, 1.2, 5.25), (5.2, 1.2, 3.4), (6.6, 1.7, 4.3)),
    "poster-z0": ((5.9, 1.5, 0.0), (4.5, 1.2, 2.5), (6.6, 1.7, 4.0)),
}


_BETWEEN = ("cabinet", "pillar", "poster-z6")  # points of interest by the far wall


def look_angles(position: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """``(yaw, pitch)`` in radians of the view from ``position`` towards ``target``."""
    f = np.asarray(target, float) - np.asarray(position, float)
    return math.atan2(f[0], f[2]), math.atan2(f[1], math.hypot(f[0], f[2]))


def pose_from_angles(
    position: torch.Tensor, yaw: torch.Tensor, pitch: torch.Tensor, roll: torch.Tensor
) -> pp.LieTensor:
    """SE3 ``(N,)`` camera-to-world poses from ``(N, 3)`` positions and ``(N,)`` angles (rad)."""
    zeros = torch.zeros_like(yaw)

    def rot(x, y, z):  # rotation by the rotation vector (x, y, z): log q is half of it
        return logq_to_pose(torch.stack([zeros, zeros, zeros, x / 2, y / 2, z / 2], dim=-1))

    to_world = rot(zeros, zeros, zeros + math.pi)
    trans = logq_to_pose(torch.cat([position, torch.zeros_like(position)], dim=-1))
    tilt = compose(rot(pitch, zeros, zeros), rot(zeros, zeros, roll))
    return compose(trans, compose(rot(zeros, yaw, zeros), compose(to_world, tilt)))


def _monotone_cubic(tk: np.ndarray, yk: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Fritsch-Carlson interpolation of ``yk`` ``(K, C)`` at times ``tk`` (increasing)."""
    h = np.diff(tk)[:, None]
    delta = np.diff(yk, axis=0) / h
    m = np.zeros_like(yk)
    d0, d1, h0, h1 = delta[:-1], delta[1:], h[:-1], h[1:]
    same_sign = d0 * d1 > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        harmonic = 3 * (h0 + h1) / ((2 * h1 + h0) / d0 + (h1 + 2 * h0) / d1)
    m[1:-1] = np.where(same_sign, harmonic, 0.0)
    k = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
    s = ((t - tk[k]) / h[k, 0])[:, None]
    hk = h[k]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * yk[k] + h10 * hk * m[k] + h01 * yk[k + 1] + h11 * hk * m[k + 1]


def _shake(rng: np.random.Generator, n: int, channels: int) -> np.ndarray:
    """Smooth zero-mean noise ``(n, channels)`` of unit-ish amplitude: three sinusoids each."""
    t = np.arange(n, dtype=float)[:, None, None]
    period = rng.uniform(8.0, 45.0, size=(1, channels, 3))
    phase = rng.uniform(0.0, 2 * np.pi, size=(1, channels, 3))
    weight = rng.uniform(0.5, 1.0, size=(1, channels, 3))
    return (weight * np.sin(2 * np.pi * t / period + phase)).sum(-1) / 1.5


class _Planner:
    def __init__(self, config: SynthConfig, rng: np.random.Generator) -> None:
        self.config, self.rng = config, rng
        self.times: list[float] = []
        self.states: list[np.ndarray] = []  # [x, y, z, yaw, pitch]

    def add(self, position: np.ndarray, target: np.ndarray, speed: float = 1.0) -> None:
        """Next keyframe: at ``position`` looking at ``target``, reached at ``speed`` times the
        configured step and turn rates."""
        position = np.clip(position, FREE_LO, FREE_HI)
        yaw, pitch = look_angles(position, target)
        if not self.states:
            self.times.append(0.0)
            self.states.append(np.array([*position, yaw, pitch]))
            return
        prev = self.states[-1]
        yaw = prev[3] + (yaw - prev[3] + math.pi) % (2 * math.pi) - math.pi  # shortest turn
        turn = math.radians(self.config.turn_deg)
        gap = max(
            float(np.linalg.norm(position - prev[:3])) / self.config.step_m,
            abs(yaw - prev[3]) / turn,
            abs(pitch - prev[4]) / turn,
        )
        gap = max(_MIN_GAP, gap / speed)
        self.times.append(self.times[-1] + math.ceil(gap))
        self.states.append(np.array([*position, yaw, pitch]))

    def hold(self, frames: int) -> None:
        """Stay (up to the shake) at the last keyframe for ``frames`` more frames."""
        if frames > 0:
            self.times.append(self.times[-1] + frames)
            self.states.append(self.states[-1].copy())

    def visit(self, poi: str) -> None:
        look, lo, hi = _POIS[poi]
        position = self.rng.uniform(lo, hi)
        self.add(position, np.asarray(look) + self.rng.normal(0.0, 0.15, size=3))

    def visit_alcove(self, name: str, dwell: int, come: float | None = None) -> float:
        """Glance into alcove ``name``: come in from side ``come`` (-1 or +1; random when
        ``None``), look straight in from the standard spot for ``dwell`` frames, turn away to
        a random side (both turns quick). Returns the side it left to."""
        spot = ALCOVE_VIEW_LOCAL + self.rng.uniform(-0.06, 0.06, size=3)
        sides = self.rng.choice([-1.0, 1.0], size=2)
        come, leave = (sides[0] if come is None else come), sides[1]
        self._beside(name, spot, come, speed=1.0)
        # Quick turns in and out keep the run of ambiguous frames short.
        quick = self.config.glance_speed
        self.add(alcove_point(name, spot), alcove_point(name, _ALCOVE_LOOK_LOCAL), speed=quick)
        self.hold(dwell)
        self._beside(name, spot, leave, speed=quick)
        return float(leave)

    def _beside(self, name: str, spot: np.ndarray, side: float, speed: float) -> None:
        """Stand beside the alcove's spot, looking along the wall towards x = 0 (``side`` -1)
        or x = 8 (+1)."""
        position = alcove_point(name, spot + np.array([0.7 * side, 0.0, -0.4]))
        self.add(position, alcove_point(name, np.array([2.5 * side, 1.3, -0.5])), speed=speed)


def _plan_tour(plan: _Planner, config: SynthConfig, rng: np.random.Generator) -> None:
    generic = sorted(_POIS)
    plan.visit(generic[int(rng.integers(len(generic)))])  # start somewhere, not at an alcove
    while plan.times[-1] < config.frames - 1:
        # Each round: the nearer alcove, a point of interest by the far wall (so the two
        # glances are never back to back, nor far apart in time), the other alcove, then
        # any point of interest.
        here = plan.states[-1][:3]
        alcoves = sorted(ALCOVE_CENTRES_X, key=lambda n: abs(ALCOVE_CENTRES_X[n] - here[0]))
        plan.visit_alcove(alcoves[0], config.lookalike_dwell)
        plan.visit(_BETWEEN[int(rng.integers(len(_BETWEEN)))])
        plan.visit_alcove(alcoves[1], config.lookalike_dwell)
        plan.visit(generic[int(rng.integers(len(generic)))])


_WALK_SWITCH = 0.2  # chance, after each glance of a look-alike walk, of moving to the other alcove


def _plan_walk(plan: _Planner, config: SynthConfig, rng: np.random.Generator) -> None:
    alcoves = sorted(ALCOVE_CENTRES_X)
    here, side = alcoves[int(rng.integers(len(alcoves)))], None
    while not plan.times or plan.times[-1] < config.frames - 1:
        # Glances repeat at one alcove, each coming back in from the side the last one left
        # to, and move on at random to the other alcove (4 m along the wall), entering it from
        # the near side: which alcove a glance shows follows from what the camera saw before,
        # not from a fixed pattern.
        side = plan.visit_alcove(here, config.lookalike_dwell, come=side)
        if rng.random() < _WALK_SWITCH:
            there = alcoves[1 - alcoves.index(here)]
            side = math.copysign(1.0, ALCOVE_CENTRES_X[here] - ALCOVE_CENTRES_X[there])
            here = there


def camera_path(config: SynthConfig, sequence: int) -> pp.LieTensor:
    """The ``config.frames`` float64 camera-to-world poses of sequence number ``sequence``."""
    plan_kind = config.plan(sequence)
    rng = np.random.default_rng([config.seed, 2, sequence])
    plan = _Planner(config, rng)
    (_plan_walk if plan_kind == "walk" else _plan_tour)(plan, config, rng)
    if len(plan.times) == 1:
        plan.hold(1)
    times = np.array(plan.times)
    states = np.array(plan.states)
    t = np.arange(config.frames, dtype=float)
    smooth = _monotone_cubic(times, states, t)
    shake = _shake(rng, config.frames, 6)
    position = np.clip(smooth[:, :3] + config.jitter_m * shake[:, :3], FREE_LO, FREE_HI)
    angles = smooth[:, 3:] + math.radians(config.jitter_deg) * shake[:, 3:5]
    roll = math.radians(config.jitter_deg) * shake[:, 5]
    return pose_from_angles(
        torch.from_numpy(position),
        torch.from_numpy(angles[:, 0]),
        torch.from_numpy(angles[:, 1]),
        torch.from_numpy(roll),
    )
