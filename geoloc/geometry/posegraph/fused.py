"""The compiled CPU backend: one Levenberg-Marquardt solve per window (numba).

The problem, rules and result record of :func:`.lm.levenberg_marquardt` with the residuals
and Jacobians of :mod:`.residuals`, as scalar code; it differs in rounding only
(docs/posegraph.md, "Backends"). First the primitives, the scalar counterpart of
:mod:`geoloc.geometry.lie` and :mod:`geoloc.geometry.quaternion` with their conventions,
series thresholds and coefficients (3x3 matrices are row-major 9-tuples, which numba keeps in
registers), and the block solve; then the kernel, every function compiled by :func:`jit`.

Which function to use: :func:`optimize_chains` (what :meth:`PoseGraph.optimize` calls);
:func:`compile_kernel` to load or compile the kernel ahead of time and time it.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar, cast

import numpy as np
import numpy.typing as npt
import torch
from numba import njit

from geoloc.geometry.lie import (
    JR_INV_SERIES,
    ONE_MINUS_COS_SERIES,
    Q2_SERIES,
    Q3_SERIES,
    SERIES_ANGLE,
    THETA_MINUS_SIN_SERIES,
)
from geoloc.geometry.posegraph import lm
from geoloc.geometry.posegraph.robust import KERNEL_CODES

__all__ = ["MODEL_CODES", "compile_kernel", "optimize_chains"]

MODEL_CODES = {"se3": 0, "paper": 1}
Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Mat3 = tuple[float, float, float, float, float, float, float, float, float]
_Fn = TypeVar("_Fn", bound=Callable[..., object])

SMALL_ANGLE2 = SERIES_ANGLE**2  # below this theta^2 the series replace the closed forms
EPS = float(np.finfo(np.float64).eps)
TINY = float(np.finfo(np.float64).tiny)
PAR = 27  # per-factor values an evaluation keeps for the linearization
OMEGA = PAR - 1  # where: the robust kernel's weight of a prior (1 without a kernel, and on edges)


def jit(fn: _Fn) -> _Fn:
    """``numba.njit`` with the kernel's settings (docs/posegraph.md, "Compilation")."""
    compiled = njit(cache=True, fastmath={"contract"}, nogil=True, error_model="numpy")(fn)
    return cast(_Fn, compiled)


@jit
def series(c: tuple[float, float, float, float], t2: float) -> float:
    """``c[0] + c[1] t2 + c[2] t2^2 + c[3] t2^3`` (one of the series of :mod:`~geoloc.geometry.lie`)."""
    return c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3]))


@jit
def qmul(
    ax: float, ay: float, az: float, aw: float, bx: float, by: float, bz: float, bw: float
) -> Quat:
    """Hamilton product ``a b``."""
    return (
        aw * bx + bw * ax + (ay * bz - az * by),
        aw * by + bw * ay + (az * bx - ax * bz),
        aw * bz + bw * az + (ax * by - ay * bx),
        aw * bw - (ax * bx + ay * by + az * bz),
    )


@jit
def qrot(qx: float, qy: float, qz: float, qw: float, x: float, y: float, z: float) -> Vec3:
    """Rotate ``(x, y, z)`` by the unit quaternion ``q``."""
    tx = 2.0 * (qy * z - qz * y)
    ty = 2.0 * (qz * x - qx * z)
    tz = 2.0 * (qx * y - qy * x)
    return (
        x + qw * tx + (qy * tz - qz * ty),
        y + qw * ty + (qz * tx - qx * tz),
        z + qw * tz + (qx * ty - qy * tx),
    )


@jit
def rotation(qx: float, qy: float, qz: float, qw: float) -> Mat3:
    """The rotation matrix of a unit quaternion."""
    xx, yy, zz, xy, xz, yz = qx * qx, qy * qy, qz * qz, qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    )  # fmt: skip


@jit
def so3_log(qx: float, qy: float, qz: float, qw: float, out: Array) -> None:
    """Rotation vector ``phi`` of a unit quaternion (hemisphere ``w >= 0``) and its angle
    functions from one ``atan2`` (docs/posegraph.md, "Backends"), into ``out[:7] = (phi_x,
    phi_y, phi_z, t2 = |phi|^2, cj, sin(theta), cos(theta))``, ``cj`` the ``c`` of ``J_r^-1(phi)
    = I + phi^/2 + c phi^2`` (sin and cos are 0 and 1 below the series threshold, unused there).
    """
    if qw < 0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    s2 = qx * qx + qy * qy + qz * qz
    if s2 < EPS:
        ratio = (1 - s2 / (3 * qw * qw)) / qw
        s = 0.0
    else:
        s = math.sqrt(s2)
        ratio = math.atan2(s, qw) / s
    px, py, pz = 2.0 * qx * ratio, 2.0 * qy * ratio, 2.0 * qz * ratio
    t2 = px * px + py * py + pz * pz
    out[0], out[1], out[2], out[3] = px, py, pz, t2
    if t2 < SMALL_ANGLE2:
        out[4], out[5], out[6] = series(JR_INV_SERIES, t2), 0.0, 1.0
        return
    theta = math.sqrt(t2)
    n = s2 + qw * qw
    out[4], out[5], out[6] = 1 / t2 - (qw / s) / (2 * theta), 2 * s * qw / n, (qw * qw - s2) / n


@jit
def compose_exp(T: Array, xi: Array, out: Array) -> None:
    """``out = T Exp(xi)`` for a pose ``T`` ``(7,)`` and a tangent ``xi = [rho, phi]`` ``(6,)``
    (full SE(3) exponential)."""
    tx, ty, tz, qx, qy, qz, qw = T[0], T[1], T[2], T[3], T[4], T[5], T[6]
    rx, ry, rz, px, py, pz = xi[0], xi[1], xi[2], xi[3], xi[4], xi[5]
    t2 = px * px + py * py + pz * pz
    h2 = 0.25 * t2
    if t2 < SMALL_ANGLE2:
        a = series(ONE_MINUS_COS_SERIES, t2)
        b = series(THETA_MINUS_SIN_SERIES, t2)
        sinc = 1 - h2 / 6 * (1 - h2 / 20 * (1 - h2 / 42))
        cos = 1 - h2 / 2 * (1 - h2 / 12 * (1 - h2 / 30))
    else:
        theta = math.sqrt(t2)
        half = 0.5 * theta
        sh, cos = math.sin(half), math.cos(half)
        a = 2 * sh * sh / t2  # (1 - cos theta) / theta^2
        b = (theta - 2 * sh * cos) / (theta * t2)  # (theta - sin theta) / theta^3
        sinc = sh / half
    ux, uy, uz = py * rz - pz * ry, pz * rx - px * rz, px * ry - py * rx  # phi x rho
    vx, vy, vz = py * uz - pz * uy, pz * ux - px * uz, px * uy - py * ux
    ex, ey, ez = rx + a * ux + b * vx, ry + a * uy + b * vy, rz + a * uz + b * vz
    sx, sy, sz = qrot(qx, qy, qz, qw, ex, ey, ez)
    out[0], out[1], out[2] = tx + sx, ty + sy, tz + sz
    out[3], out[4], out[5], out[6] = qmul(
        qx, qy, qz, qw, 0.5 * px * sinc, 0.5 * py * sinc, 0.5 * pz * sinc, cos
    )


@jit
def jr_inv_so3(log: Array) -> Mat3:
    """``J_r^-1(phi) = I + phi^/2 + cj phi^2`` from the ``out`` of :func:`so3_log`."""
    px, py, pz, t2, cj = log[0], log[1], log[2], log[3], log[4]
    e = 1 - cj * t2
    return (
        e + cj * px * px, cj * px * py - 0.5 * pz, cj * px * pz + 0.5 * py,
        cj * py * px + 0.5 * pz, e + cj * py * py, cj * py * pz - 0.5 * px,
        cj * pz * px - 0.5 * py, cj * pz * py + 0.5 * px, e + cj * pz * pz,
    )  # fmt: skip


@jit
def jr_inv_se3(xi: Array) -> tuple[Mat3, Mat3]:
    """``(K, L)`` of ``J_r^-1([rho, phi]) = [[K, L], [0, K]]`` (``xi``: ``rho``, then the ``out``
    of :func:`so3_log`): ``L = -K Q(-rho, -phi) K`` as in :mod:`~geoloc.geometry.lie`."""
    rx, ry, rz, px, py, pz = xi[0], xi[1], xi[2], xi[3], xi[4], xi[5]
    t2, sin, cos = xi[6], xi[8], xi[9]
    K = jr_inv_so3(xi[3:])
    if t2 < SMALL_ANGLE2:
        c1 = series(THETA_MINUS_SIN_SERIES, t2)
        c2 = series(Q2_SERIES, t2)
        c3 = series(Q3_SERIES, t2)
    else:
        theta = math.sqrt(t2)
        s4 = t2 * t2
        c1 = (theta - sin) / (theta * t2)
        c2 = (0.5 * t2 + cos - 1) / s4
        c3 = (2 * theta - 3 * sin + theta * cos) / (2 * s4 * theta)
    rx, ry, rz = -rx, -ry, -rz  # rho' = -rho, phi' = -phi
    fx, fy, fz = -px, -py, -pz
    d = fx * rx + fy * ry + fz * rz
    ax, ay, az = fy * rz - fz * ry, fz * rx - fx * rz, fx * ry - fy * rx  # phi' x rho'
    bx, by, bz = fy * az - fz * ay, fz * ax - fx * az, fx * ay - fy * ax
    g = (c2 - c1) * d
    sx, sy, sz = (
        0.5 * rx + c2 * bx + g * fx,
        0.5 * ry + c2 * by + g * fy,
        0.5 * rz + c2 * bz + g * fz,
    )
    e = 2 * d * (c3 * t2 - c1)
    ux, uy, uz = c1 * rx, c1 * ry, c1 * rz
    h = -2 * c3 * d
    vx, vy, vz = ux + h * fx, uy + h * fy, uz + h * fz
    # Q = e I + skew^ + u phi'^T + phi' (u + v)^T
    Q = (
        ux * fx + fx * vx + e, ux * fy + fx * vy - sz, ux * fz + fx * vz + sy,
        uy * fx + fy * vx + sz, uy * fy + fy * vy + e, uy * fz + fy * vz - sx,
        uz * fx + fz * vx - sy, uz * fy + fz * vy + sx, uz * fz + fz * vz + e,
    )  # fmt: skip
    L = mul(K, mul(Q, K))
    return K, (-L[0], -L[1], -L[2], -L[3], -L[4], -L[5], -L[6], -L[7], -L[8])


@jit
def mul(a: Mat3, b: Mat3) -> Mat3:
    """``a b``."""
    return (
        a[0] * b[0] + a[1] * b[3] + a[2] * b[6],
        a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
        a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
        a[3] * b[0] + a[4] * b[3] + a[5] * b[6],
        a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
        a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
        a[6] * b[0] + a[7] * b[3] + a[8] * b[6],
        a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
        a[6] * b[2] + a[7] * b[5] + a[8] * b[8],
    )


@jit
def atb(a: Mat3, b: Mat3) -> Mat3:
    """``a^T b``."""
    return mul((a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]), b)


@jit
def atv(a: Mat3, x: float, y: float, z: float) -> Vec3:
    """``a^T (x, y, z)``."""
    return (
        a[0] * x + a[3] * y + a[6] * z,
        a[1] * x + a[4] * y + a[7] * z,
        a[2] * x + a[5] * y + a[8] * z,
    )


@jit
def solve_damped_block_tridiagonal(
    D: Array, A: Array, g: Array, dm: Array, lam: float,
    Lc: Array, V: Array, v: Array, x: Array, S: Array,
) -> None:  # fmt: skip
    """``x`` ``(N, 6)`` solving ``(H + lam diag(max(dm, tiny))) x = -g``, ``H`` block tridiagonal
    with diagonal blocks ``D[i]`` and ``A[i] = H[i, i-1]`` (``(N, 6, 6)``, ``A[0]`` unread).

    One-sided block Cholesky: ``S_i = D_i - V_i^T V_i``, ``V_i = L_{i-1}^-1 A_i^T``, ``L_i L_i^T
    = S_i``; ``Lc[i]`` keeps the reciprocal on its diagonal (NaN where ``S_i`` is not positive
    definite: ``x`` is then NaN and the step rejected). The other arrays are scratch.
    """
    N = D.shape[0]
    for i in range(N):
        L = Lc[i]
        for r in range(6):  # lower triangle of S_i
            for s in range(r + 1):
                acc = D[i, r, s]
                if i > 0:
                    for k in range(6):
                        acc -= V[i, k, r] * V[i, k, s]
                S[r, s] = acc
            S[r, r] += lam * max(dm[i, r], TINY)
        for j in range(6):  # Cholesky, column by column
            acc = S[j, j]
            for k in range(j):
                acc -= L[j, k] * L[j, k]
            inv = 1.0 / math.sqrt(acc)
            L[j, j] = inv
            for r in range(j + 1, 6):
                t = S[r, j]
                for k in range(j):
                    t -= L[r, k] * L[j, k]
                L[r, j] = t * inv
        for r in range(6):  # v_i = L^-1 (b_i - V_i^T v_{i-1}), b = -g
            acc = -g[i, r]
            if i > 0:
                for k in range(6):
                    acc -= V[i, k, r] * v[i - 1, k]
            for k in range(r):
                acc -= L[r, k] * v[i, k]
            v[i, r] = acc * L[r, r]
        if i + 1 < N:  # V_{i+1} = L^-1 A_{i+1}^T
            for r in range(6):
                for col in range(6):
                    acc = A[i + 1, col, r]
                    for k in range(r):
                        acc -= L[r, k] * V[i + 1, k, col]
                    V[i + 1, r, col] = acc * L[r, r]
    for i in range(N - 1, -1, -1):  # L_i^T x_i = v_i - V_{i+1} x_{i+1}
        L = Lc[i]
        for r in range(5, -1, -1):
            acc = v[i, r]
            if i + 1 < N:
                for k in range(6):
                    acc -= V[i + 1, r, k] * x[i + 1, k]
            for k in range(r + 1, 6):
                acc -= L[k, r] * x[i, k]
            x[i, r] = acc * L[r, r]


@jit
def _robust(model: int, kind: int, k: float, plain: float) -> tuple[float, float]:
    """:func:`.robust.prior_kernel` of one prior: ``(cost, omega)``; ``kind``: ``KERNEL_CODES``."""
    if model == 0:  # plain = x^2, the squared whitened norm
        if kind == 1:
            if plain <= k * k:
                return 0.5 * plain, 1.0
            x = math.sqrt(plain)
            return k * x - 0.5 * k * k, k / x
        ratio = plain / (k * k)
        return 0.5 * k * k * math.log1p(ratio), 1.0 / (1.0 + ratio)
    if kind == 1:  # plain = d, the weighted L1 distance
        if plain <= k:
            return plain, 1.0
        return k * (1.0 + math.log(plain / k)), k / plain
    ratio = plain / k
    return k * math.atan(ratio), 1.0 / (1.0 + ratio * ratio)


@jit
def _evaluate(
    model: int, kind: int, k: float, X: Array, Z: Array, Zi: Array, w: Array, c: float,
    par: Array,
) -> float:  # fmt: skip
    """Cost at node poses ``X`` ``(N, 7)`` (``Zi = Z^-1``, ``w`` ``(F, 6)``); fills ``par``
    ``(F, PAR)`` for :func:`_linearize`: ``"se3"``: ``rho``, then the :func:`.so3_log` block
    of ``phi`` at 3; ``"paper"``: ``r``, ``sqrt(r^2 + c^2)``, the blocks of ``phi_C`` at
    12 and ``phi_AZ`` at 19; both: the robust weight at :data:`OMEGA`.
    """
    N, F = X.shape[0], Z.shape[0]
    cost = 0.0
    for f in range(F):
        ci = f if f < N else f - N + 1
        cx, cy, cz = X[ci, 0], X[ci, 1], X[ci, 2]
        cqx, cqy, cqz, cqw = X[ci, 3], X[ci, 4], X[ci, 5], X[ci, 6]
        if model == 0:
            # Log(Z^-1 A^-1 C) = Log((R_A R_Z)^T (t_C - t_A) + t_{Z^-1}, (q_A q_Z)^-1 q_C).
            zqx, zqy, zqz, zqw = Zi[f, 3], Zi[f, 4], Zi[f, 5], Zi[f, 6]
            if f < N:
                qx, qy, qz, qw = zqx, zqy, zqz, zqw
                dx, dy, dz = cx, cy, cz
            else:
                a = f - N
                qx, qy, qz, qw = qmul(zqx, zqy, zqz, zqw, -X[a, 3], -X[a, 4], -X[a, 5], X[a, 6])
                dx, dy, dz = cx - X[a, 0], cy - X[a, 1], cz - X[a, 2]
            ex, ey, ez = qrot(qx, qy, qz, qw, dx, dy, dz)
            tx, ty, tz = ex + Zi[f, 0], ey + Zi[f, 1], ez + Zi[f, 2]
            eqx, eqy, eqz, eqw = qmul(qx, qy, qz, qw, cqx, cqy, cqz, cqw)
            so3_log(eqx, eqy, eqz, eqw, par[f, 3:10])
            px, py, pz, cj = par[f, 3], par[f, 4], par[f, 5], par[f, 7]
            ax, ay, az = py * tz - pz * ty, pz * tx - px * tz, px * ty - py * tx  # phi x t
            bx, by, bz = py * az - pz * ay, pz * ax - px * az, px * ay - py * ax
            par[f, 0] = tx - 0.5 * ax + cj * bx
            par[f, 1] = ty - 0.5 * ay + cj * by
            par[f, 2] = tz - 0.5 * az + cj * bz
            plain = 0.0
            for j in range(6):
                plain += w[f, j] * par[f, j] * par[f, j]
            plain_cost = 0.5 * plain
        else:
            if f < N:
                tx, ty, tz = Z[f, 0], Z[f, 1], Z[f, 2]
                qx, qy, qz, qw = Z[f, 3], Z[f, 4], Z[f, 5], Z[f, 6]
            else:
                a = f - N
                aqx, aqy, aqz, aqw = X[a, 3], X[a, 4], X[a, 5], X[a, 6]
                sx, sy, sz = qrot(aqx, aqy, aqz, aqw, Z[f, 0], Z[f, 1], Z[f, 2])
                tx, ty, tz = X[a, 0] + sx, X[a, 1] + sy, X[a, 2] + sz
                qx, qy, qz, qw = qmul(aqx, aqy, aqz, aqw, Z[f, 3], Z[f, 4], Z[f, 5], Z[f, 6])
            so3_log(cqx, cqy, cqz, cqw, par[f, 12:19])
            so3_log(qx, qy, qz, qw, par[f, 19:26])
            par[f, 0], par[f, 1], par[f, 2] = cx - tx, cy - ty, cz - tz
            for j in range(3):
                par[f, 3 + j] = 0.5 * (par[f, 12 + j] - par[f, 19 + j])
            plain = 0.0
            for j in range(6):
                root = math.sqrt(par[f, j] * par[f, j] + c * c)
                par[f, 6 + j] = root
                plain += w[f, j] * (root - c)
            plain_cost = plain
        if kind != 0 and f < N:
            term, omega = _robust(model, kind, k, plain)
            par[f, OMEGA] = omega
            cost += term
        else:
            par[f, OMEGA] = 1.0
            cost += plain_cost
    return cost


@jit
def _add(H: Array, h: int, r0: int, c0: int, m: Mat3, s: float) -> None:
    """``H[h, r0:r0+3, c0:c0+3] += s m``."""
    for i in range(3):
        for j in range(3):
            H[h, r0 + i, c0 + j] += s * m[3 * i + j]


@jit
def _linearize_se3(X: Array, w: Array, par: Array, D: Array, A: Array, g: Array) -> None:
    """The ``"se3"`` part of :func:`_linearize` on 3x3 blocks: ``dr/dC = [[K, L], [0, K]]``,
    ``dr/dA = -J_r^-1 Ad(S) = -[[P, Mp], [0, P]]`` with ``S = C^-1 A``, ``P = K R_S``,
    ``Mp = (K t_S^ + L) R_S``; weights ``w1`` (translation), ``w2`` (rotation). Only the
    upper triangle of each diagonal ``D`` block is written (the caller mirrors it).
    """
    N, F = X.shape[0], par.shape[0]
    for f in range(F):
        ci = f if f < N else f - N + 1
        K, L = jr_inv_se3(par[f])
        om = par[f, OMEGA]
        w1, w2 = om * w[f, 0], om * w[f, 3]
        u0, u1, u2 = w1 * par[f, 0], w1 * par[f, 1], w1 * par[f, 2]
        u3, u4, u5 = w2 * par[f, 3], w2 * par[f, 4], w2 * par[f, 5]
        KK = atb(K, K)
        _add(D, ci, 0, 0, KK, w1)
        _add(D, ci, 0, 3, atb(K, L), w1)
        _add(D, ci, 3, 3, atb(L, L), w1)
        _add(D, ci, 3, 3, KK, w2)
        kt, lt, kr = atv(K, u0, u1, u2), atv(L, u0, u1, u2), atv(K, u3, u4, u5)
        for i in range(3):
            g[ci, i] += kt[i]
            g[ci, 3 + i] += lt[i] + kr[i]
        if f < N:
            continue
        ai = f - N
        iqx, iqy, iqz, iqw = -X[ci, 3], -X[ci, 4], -X[ci, 5], X[ci, 6]
        dx, dy, dz = X[ci, 0] - X[ai, 0], X[ci, 1] - X[ai, 1], X[ci, 2] - X[ai, 2]
        sx, sy, sz = qrot(iqx, iqy, iqz, iqw, dx, dy, dz)
        sx, sy, sz = -sx, -sy, -sz  # t_S
        R = rotation(*qmul(iqx, iqy, iqz, iqw, X[ai, 3], X[ai, 4], X[ai, 5], X[ai, 6]))
        M = (
            K[1] * sz - K[2] * sy + L[0], K[2] * sx - K[0] * sz + L[1], K[0] * sy - K[1] * sx + L[2],
            K[4] * sz - K[5] * sy + L[3], K[5] * sx - K[3] * sz + L[4], K[3] * sy - K[4] * sx + L[5],
            K[7] * sz - K[8] * sy + L[6], K[8] * sx - K[6] * sz + L[7], K[6] * sy - K[7] * sx + L[8],
        )  # fmt: skip
        P, Mp = mul(K, R), mul(M, R)
        PP = atb(P, P)
        _add(D, ai, 0, 0, PP, w1)
        _add(D, ai, 0, 3, atb(P, Mp), w1)
        _add(D, ai, 3, 3, atb(Mp, Mp), w1)
        _add(D, ai, 3, 3, PP, w2)
        # H_ca = Jc^T W dr/dA = -[[w1 K^T P, w1 K^T Mp], [w1 L^T P, w1 L^T Mp + w2 K^T P]].
        KP = atb(K, P)
        _add(A, ci, 0, 0, KP, -w1)
        _add(A, ci, 0, 3, atb(K, Mp), -w1)
        _add(A, ci, 3, 0, atb(L, P), -w1)
        _add(A, ci, 3, 3, atb(L, Mp), -w1)
        _add(A, ci, 3, 3, KP, -w2)
        pt, mt, pr = atv(P, u0, u1, u2), atv(Mp, u0, u1, u2), atv(P, u3, u4, u5)
        for i in range(3):
            g[ai, i] -= pt[i]
            g[ai, 3 + i] -= mt[i] + pr[i]


@jit
def _jtwj(Ja: Array, Jb: Array, w: Array, WB: Array, H: Array, h: int, symmetric: bool) -> None:
    """``H[h] += Ja^T diag(w) Jb`` (``symmetric``: ``Ja is Jb``, the bottom-left block of
    ``H[h]`` is left for the caller to mirror)."""
    for k in range(6):
        for j in range(6):
            WB[k, j] = w[k] * Jb[k, j]
    for i in range(3):
        for j in range(6):
            acc = Ja[0, i] * WB[0, j] + Ja[1, i] * WB[1, j] + Ja[2, i] * WB[2, j]
            H[h, i, j] += acc
    for i in range(3, 6):
        if not symmetric:
            for j in range(3):
                acc = Ja[0, i] * WB[0, j] + Ja[1, i] * WB[1, j] + Ja[2, i] * WB[2, j]
                H[h, i, j] += acc
        for j in range(3, 6):
            acc = 0.0
            for k in range(6):
                acc += Ja[k, i] * WB[k, j]
            H[h, i, j] += acc


@jit
def _jtu_diag(J: Array, u: Array, w: Array, g: Array, dm: Array, h: int) -> None:
    """``g[h] += J^T u`` and ``dm[h] += diag(J^T diag(w) J)`` for ``J = [[K1, L], [0, K2]]``."""
    for i in range(3):
        g[h, i] += J[0, i] * u[0] + J[1, i] * u[1] + J[2, i] * u[2]
        dm[h, i] += J[0, i] * J[0, i] * w[0] + J[1, i] * J[1, i] * w[1] + J[2, i] * J[2, i] * w[2]
    for i in range(3, 6):
        acc, diag = 0.0, 0.0
        for k in range(6):
            acc += J[k, i] * u[k]
            diag += J[k, i] * J[k, i] * w[k]
        g[h, i] += acc
        dm[h, i] += diag


@jit
def _linearize_paper(
    X: Array, Z: Array, w: Array, c: float, par: Array,
    D: Array, A: Array, g: Array, dm: Array, ws: Array, vs: Array,
) -> None:  # fmt: skip
    """The ``"paper"`` part of :func:`_linearize`: ``H = J^T diag(w rho'') J``, gradient
    ``J^T (w rho')``, damping ``diag(J^T diag(w rho' / r) J)``."""
    N, F = X.shape[0], Z.shape[0]
    Jc, Ja, WB = ws[0], ws[1], ws[2]
    u, hw, dw = vs[0], vs[1], vs[2]
    for f in range(F):
        ci = f if f < N else f - N + 1
        ai = f - N
        for j in range(6):
            root = par[f, 6 + j]
            wj = par[f, OMEGA] * w[f, j]
            u[j] = wj * par[f, j] / root
            hw[j] = wj * (c * c) / (root * root * root)
            dw[j] = wj / root
        # dr/dC = [[R_C, 0], [0, J_r^-1(phi_C) / 2]].
        R = rotation(X[ci, 3], X[ci, 4], X[ci, 5], X[ci, 6])
        Kc = jr_inv_so3(par[f, 12:])
        for i in range(3):
            for j in range(3):
                Jc[i, j] = R[3 * i + j]
                Jc[i, 3 + j] = 0.0
                Jc[3 + i, 3 + j] = 0.5 * Kc[3 * i + j]
        _jtwj(Jc, Jc, hw, WB, D, ci, True)
        _jtu_diag(Jc, u, dw, g, dm, ci)
        if f < N:
            continue
        # dr/dA = [[-R_A, R_A t_Z^], [0, -J_r^-1(phi_AZ) R_Z^T / 2]].
        R = rotation(X[ai, 3], X[ai, 4], X[ai, 5], X[ai, 6])
        zx, zy, zz = Z[f, 0], Z[f, 1], Z[f, 2]
        for i in range(3):
            r0, r1, r2 = R[3 * i], R[3 * i + 1], R[3 * i + 2]
            Ja[i, 0], Ja[i, 1], Ja[i, 2] = -r0, -r1, -r2
            Ja[i, 3] = r1 * zz - r2 * zy
            Ja[i, 4] = r2 * zx - r0 * zz
            Ja[i, 5] = r0 * zy - r1 * zx
        Kaz = jr_inv_so3(par[f, 19:])
        Rz = rotation(Z[f, 3], Z[f, 4], Z[f, 5], Z[f, 6])
        for i in range(3):
            h0, h1, h2 = 0.5 * Kaz[3 * i], 0.5 * Kaz[3 * i + 1], 0.5 * Kaz[3 * i + 2]
            for j in range(3):
                Ja[3 + i, 3 + j] = -(h0 * Rz[3 * j] + h1 * Rz[3 * j + 1] + h2 * Rz[3 * j + 2])
        _jtwj(Ja, Ja, hw, WB, D, ai, True)
        _jtwj(Jc, Ja, hw, WB, A, ci, False)
        _jtu_diag(Ja, u, dw, g, dm, ai)


@jit
def _linearize(
    model: int, X: Array, Z: Array, w: Array, c: float, par: Array,
    D: Array, A: Array, g: Array, dm: Array, ws: Array, vs: Array,
) -> None:  # fmt: skip
    """Normal equations at the evaluated ``X``: ``D``, ``A`` ``(N, 6, 6)`` (``A[i] = H[i, i-1]``),
    gradient ``g`` and damping ``dm`` ``(N, 6)``."""
    D[:] = 0.0
    A[:] = 0.0
    g[:] = 0.0
    dm[:] = 0.0
    if model == 0:
        _linearize_se3(X, w, par, D, A, g)
    else:
        _linearize_paper(X, Z, w, c, par, D, A, g, dm, ws, vs)
    for i in range(X.shape[0]):
        for r in range(3, 6):
            for s in range(3):
                D[i, r, s] = D[i, s, r]
        if model == 0:
            for j in range(6):
                dm[i, j] = D[i, j, j]


@jit
def _solve_windows(
    model: int, kind: int, k: float, Z_all: Array, w_all: Array, c: float, X_all: Array,
    max_iterations: int, tol: float, step_tol: float, resolution: float,
    costs: Array, iters: IntArray, statuses: IntArray, hist_all: Array,
) -> None:  # fmt: skip
    """LM on each window ``X_all[b]`` ``(N, 7)``, in place, by the rules of
    :func:`.lm.levenberg_marquardt`, line by line: ``costs``, ``iters``, ``statuses`` per
    window, ``hist_all[b, k]`` the cost after ``k`` iterations.
    """
    N, F = X_all.shape[1], Z_all.shape[1]
    # Scratch, reused by every window.
    par, par_new, Zi = np.empty((F, PAR)), np.empty((F, PAR)), np.empty((F, 7))
    g, dm, v, x = np.empty((N, 6)), np.empty((N, 6)), np.empty((N, 6)), np.empty((N, 6))
    D, A, Lc, V = np.empty((N, 6, 6)), np.empty((N, 6, 6)), np.empty((N, 6, 6)), np.empty((N, 6, 6))
    X_new, S, ws, vs = np.empty((N, 7)), np.empty((6, 6)), np.empty((3, 6, 6)), np.empty((3, 6))
    shared = w_all.shape[0] == 1  # one set of weights for every window
    for b in range(X_all.shape[0]):
        Z, X, hist = Z_all[b], X_all[b], hist_all[b]
        w = w_all[0] if shared else w_all[b]
        for f in range(F):  # Z^-1 = (-R^T t, q^-1)
            qx, qy, qz, qw = -Z[f, 3], -Z[f, 4], -Z[f, 5], Z[f, 6]
            tx, ty, tz = qrot(qx, qy, qz, qw, Z[f, 0], Z[f, 1], Z[f, 2])
            Zi[f, 0], Zi[f, 1], Zi[f, 2] = -tx, -ty, -tz
            Zi[f, 3], Zi[f, 4], Zi[f, 5], Zi[f, 6] = qx, qy, qz, qw
        cost = _evaluate(model, kind, k, X, Z, Zi, w, c, par)
        _linearize(model, X, Z, w, c, par, D, A, g, dm, ws, vs)
        status = lm.CONVERGED if cost == 0 else lm.RUNNING
        lam, nu = lm.LAMBDA_INIT, 2.0
        hist[0] = cost
        iterations = 0
        for _ in range(max_iterations):
            if status != lm.RUNNING:
                break
            solve_damped_block_tridiagonal(D, A, g, dm, lam, Lc, V, v, x, S)
            gd, dmd, largest, finite = 0.0, 0.0, 0.0, True
            for i in range(N):
                for j in range(6):
                    gd += g[i, j] * x[i, j]
                    dmd += dm[i, j] * x[i, j] * x[i, j]
                    largest = max(largest, abs(x[i, j]))
                    finite = finite and not math.isnan(x[i, j])
                compose_exp(X[i], x[i], X_new[i])
            predicted = 0.5 * (lam * dmd - gd)
            cost_new = _evaluate(model, kind, k, X_new, Z, Zi, w, c, par_new)
            change = cost - cost_new
            noise = resolution * cost
            accept = (cost_new < cost) or ((cost_new <= cost + noise) and (lam <= 1))
            flat = abs(change) <= noise
            small_step = finite and largest <= step_tol  # a NaN step is never small (torch: amax)
            if small_step and (flat or (accept and (change <= tol * cost or cost_new == 0))):
                status = lm.CONVERGED
            iterations += 1
            if accept:
                X[:] = X_new
                cost = cost_new
                par, par_new = par_new, par
                if status == lm.RUNNING:
                    _linearize(model, X, Z, w, c, par, D, A, g, dm, ws, vs)
                gain = change / max(predicted, TINY)
                shrink = max(1 - (2 * gain - 1) ** 3, 1 / 3)
                lam = max(lam * shrink, lm.LAMBDA_MIN)
                nu = 2.0
            else:
                lam *= nu
                nu *= 2
            hist[iterations] = cost
            if status == lm.RUNNING and lam > lm.LAMBDA_MAX:
                status = lm.DAMPING_LIMIT
        if status == lm.RUNNING:
            status = lm.ITERATION_LIMIT
        costs[b], iters[b], statuses[b] = cost, iterations, status


def optimize_chains(
    model: str,
    Z: torch.Tensor,
    w: torch.Tensor,
    smoothing: float,
    robust: tuple[str, float] | None,
    X0: torch.Tensor,
    max_iterations: int,
    tol: float,
    step_tol: float,
    threads: int = 1,
) -> lm.LMState:
    """Solve ``B`` chains from ``X0`` ``(B, N, 7)`` (``threads > 1``: slices of the batch in
    parallel): measurements ``Z`` ``(B, F, 7)``, weights ``w`` ``(1 or B, F, 6)`` equal within
    each triple (the ``"se3"`` linearization relies on it), the rest as
    :meth:`PoseGraph.optimize`; the record of :func:`.lm.levenberg_marquardt`, in ``X0``'s dtype.
    """
    dtype = X0.dtype
    X = np.array(X0.detach().to(torch.float64).numpy(), order="C")  # a copy: solved in place
    Zn = Z.detach().to(torch.float64).contiguous().numpy()
    wn = w.detach().to(torch.float64).contiguous().numpy()
    B = X.shape[0]
    cost, hist = np.empty(B), np.empty((B, max_iterations + 1))
    iters, status = np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int64)
    kind, k = (None, 1.0) if robust is None else robust
    F, N = Zn.shape[1], X.shape[1]
    resolution = lm.cost_resolution(Z.dtype, 6 * (F + N - 1))  # as the torch backend counts terms
    settings = (int(max_iterations), float(tol), float(step_tol), resolution)
    code, c, shared = MODEL_CODES[model], float(smoothing), wn.shape[0] == 1

    def run(lo: int, hi: int) -> None:
        _solve_windows(
            code, KERNEL_CODES[kind], float(k), Zn[lo:hi], wn if shared else wn[lo:hi], c,
            X[lo:hi], *settings, cost[lo:hi], iters[lo:hi], status[lo:hi], hist[lo:hi],
        )  # fmt: skip

    threads = max(1, min(int(threads), B))
    if threads == 1:
        run(0, B)
    else:
        bounds = np.linspace(0, B, threads + 1).astype(int)
        with ThreadPoolExecutor(threads) as pool:
            for job in [pool.submit(run, lo, hi) for lo, hi in itertools.pairwise(bounds)]:
                job.result()
    T = int(iters.max()) if iters.size else 0
    hist = np.where(np.arange(T + 1)[None, :] > iters[:, None], cost[:, None], hist[:, : T + 1])
    return lm.LMState(
        torch.from_numpy(X).to(dtype).permute(2, 1, 0),
        torch.from_numpy(cost).to(dtype),
        torch.from_numpy(iters),
        torch.from_numpy(status),
        torch.from_numpy(np.ascontiguousarray(hist.T)).to(dtype),
    )


def compile_kernel() -> float:
    """Compile the kernel (or load it from numba's cache) by solving a tiny problem; seconds."""
    start = time.perf_counter()
    Z = torch.zeros(1, 3, 7, dtype=torch.float64)
    Z[..., 6] = 1.0
    for model in MODEL_CODES:
        optimize_chains(model, Z, torch.ones(1, 3, 6), 1e-3, None, Z[:, :2], 2, 0.0, 1.0)
    return time.perf_counter() - start
