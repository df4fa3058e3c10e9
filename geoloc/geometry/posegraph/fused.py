"""Fused CPU kernel: one compiled Levenberg-Marquardt solve per window (numba).

The same problem, rules and result record as :func:`.lm.levenberg_marquardt` with the
residuals of :mod:`.residuals`, for the graphs it covers: ``B`` independent chains of ``N``
poses (priors on every node, edges ``(i, i+1)``, no extra edges), models ``"se3"`` and
``"paper"``. Where the torch path is bound by the fixed cost of about a thousand small tensor
operations per iteration, this kernel runs each window's whole solve as scalar compiled code
whose working set (a few kilobytes for a 7-pose window) stays in the L1 cache.

Conventions: arrays batch-first ``(B, N, 7)`` (rows ``tx ty tz qx qy qz qw``), float64 (a
float32 problem is solved in float64 arithmetic with float32's tolerances). Tangent
``[rho, phi]``, right perturbations ``X Exp(delta)``, full SE(3) ``Exp``/``Log``, the series
thresholds and coefficients of :mod:`geoloc.geometry.lie`. Jacobians are the analytic
``[[K1, L], [0, K2]]`` blocks of :mod:`.residuals`; the gradient is ``J^T u`` per factor. The
``6N x 6N`` normal equations are block tridiagonal with 6x6 blocks and are solved by block
Cholesky (one-sided block elimination, ``N`` sequential 6x6 factorizations, ``O(N)``).
LM: Marquardt damping with ``diag(J^T diag(damp) J)``, Nielsen's update, the stopping tests
and status codes of :mod:`.lm`.

For ``"se3"`` windows of up to :data:`.lanes.MAX_NODES` poses, :func:`solve_windows` hands
every full chunk of :data:`.lanes.CH` windows to :mod:`.lanes` (the same solve, SIMD across windows) and only the
rest to this kernel.

Compiled with ``cache=True`` (the first call in a fresh environment compiles for some
seconds and writes the cache next to this file; later processes load it) and ``nogil=True``
(:func:`solve_windows` may run slices of the batch in several threads).

Which function to use: :func:`optimize_chains` (torch tensors in and out, what
:meth:`PoseGraph.optimize` calls), :func:`solve_windows` (NumPy, in place);
:func:`compile_kernel` to load or compile the kernel ahead of time and time it.
"""

from __future__ import annotations

import itertools
import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from numba import njit

from geoloc.geometry.lie import _A, _C1, _C2, _C3, _CJ, _SERIES_ANGLE
from geoloc.geometry.posegraph.lm import (
    CONVERGED,
    DAMPING_LIMIT,
    ITERATION_LIMIT,
    LAMBDA_INIT,
    LAMBDA_MAX,
    LAMBDA_MIN,
    RUNNING,
)

__all__ = ["MODEL_CODES", "compile_kernel", "optimize_chains", "solve_windows"]

MODEL_CODES = {"se3": 0, "paper": 1}

# "contract" lets LLVM fuse multiply-adds; NaN and infinity semantics are kept, and with
# NumPy's error model a division by zero gives inf instead of raising (a failed Cholesky must
# turn into a rejected step, as in the torch path, not into an exception).
_FLAGS = {"contract"}
_SMALL2 = _SERIES_ANGLE**2
_EPS = float(np.finfo(np.float64).eps)
_TINY = float(np.finfo(np.float64).tiny)
_A0, _A1, _A2, _A3 = _A
_B0, _B1, _B2, _B3 = _C1
_D0, _D1, _D2, _D3 = _C2
_E0, _E1, _E2, _E3 = _C3
_J0, _J1, _J2, _J3 = _CJ


def _jit(fn):
    return njit(cache=True, fastmath=_FLAGS, nogil=True, error_model="numpy")(fn)


# ---- quaternions and rotations (x, y, z, w), scalars in and out -------------------------


@_jit
def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    return (
        aw * bx + bw * ax + (ay * bz - az * by),
        aw * by + bw * ay + (az * bx - ax * bz),
        aw * bz + bw * az + (ax * by - ay * bx),
        aw * bw - (ax * bx + ay * by + az * bz),
    )


@_jit
def _qrot(qx, qy, qz, qw, x, y, z):
    tx = 2.0 * (qy * z - qz * y)
    ty = 2.0 * (qz * x - qx * z)
    tz = 2.0 * (qx * y - qy * x)
    return (
        x + qw * tx + (qy * tz - qz * ty),
        y + qw * ty + (qz * tx - qx * tz),
        z + qw * tz + (qx * ty - qy * tx),
    )


@_jit
def _rotation_matrix(qx, qy, qz, qw, R):
    xx, yy, zz, xy, xz, yz = qx * qx, qy * qy, qz * qz, qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)


@_jit
def _so3_log(qx, qy, qz, qw):
    """Rotation vector ``phi`` of a unit quaternion (hemisphere ``w >= 0``) and its angle
    functions: ``(phi_x, phi_y, phi_z, t2 = |phi|^2, cj, sin(theta), cos(theta))``.

    ``cj`` is the ``c`` of ``J_r^-1(phi) = I + phi^/2 + c phi^2``. With ``theta / 2 =
    atan2(s, w)``, ``s = |q_xyz|``, the half-angle cotangent is ``w / s`` and the double
    angle's sine and cosine are ``2 s w / n`` and ``(w^2 - s^2) / n``, ``n = s^2 + w^2``:
    one ``atan2`` for everything the log and its Jacobians need. Below the series threshold
    the sine and cosine are unused (the series serve small angles) and returned as 0, 1.
    """
    if qw < 0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    s2 = qx * qx + qy * qy + qz * qz
    if s2 < _EPS:
        ratio = (1 - s2 / (3 * qw * qw)) / qw
        s = 0.0
    else:
        s = math.sqrt(s2)
        ratio = math.atan2(s, qw) / s
    px, py, pz = 2.0 * qx * ratio, 2.0 * qy * ratio, 2.0 * qz * ratio
    t2 = px * px + py * py + pz * pz
    if t2 < _SMALL2:
        return px, py, pz, t2, _J0 + t2 * (_J1 + t2 * (_J2 + t2 * _J3)), 0.0, 1.0
    theta = math.sqrt(t2)
    n = s2 + qw * qw
    return px, py, pz, t2, 1 / t2 - (qw / s) / (2 * theta), 2 * s * qw / n, (qw * qw - s2) / n


@_jit
def _log_quaternion(qx, qy, qz, qw, out, k, o):
    """:func:`_so3_log` into ``out[k, o : o + 7]``."""
    px, py, pz, t2, cj, sn, cs = _so3_log(qx, qy, qz, qw)
    out[k, o], out[k, o + 1], out[k, o + 2], out[k, o + 3] = px, py, pz, t2
    out[k, o + 4], out[k, o + 5], out[k, o + 6] = cj, sn, cs


@_jit
def _compose_exp(tx, ty, tz, qx, qy, qz, qw, rx, ry, rz, px, py, pz):
    """``[t, q] Exp([rho, phi])`` (full SE(3) exponential), as 7 scalars ``t', q'``."""
    t2 = px * px + py * py + pz * pz
    h2 = 0.25 * t2
    if t2 < _SMALL2:
        a = _A0 + t2 * (_A1 + t2 * (_A2 + t2 * _A3))
        b = _B0 + t2 * (_B1 + t2 * (_B2 + t2 * _B3))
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
    sx, sy, sz = _qrot(qx, qy, qz, qw, ex, ey, ez)
    fx, fy, fz, fw = _qmul(qx, qy, qz, qw, 0.5 * px * sinc, 0.5 * py * sinc, 0.5 * pz * sinc, cos)
    return tx + sx, ty + sy, tz + sz, fx, fy, fz, fw


@_jit
def _retract(X, i, delta, out):
    """``out[i] = X[i] Exp(delta[i])``."""
    (
        out[i, 0],
        out[i, 1],
        out[i, 2],
        out[i, 3],
        out[i, 4],
        out[i, 5],
        out[i, 6],
    ) = _compose_exp(
        X[i, 0], X[i, 1], X[i, 2], X[i, 3], X[i, 4], X[i, 5], X[i, 6],
        delta[i, 0], delta[i, 1], delta[i, 2], delta[i, 3], delta[i, 4], delta[i, 5],
    )  # fmt: skip


@_jit
def _jr_inv_so3(par, k, o, M, r0, c0, scale):
    """``M[r0:r0+3, c0:c0+3] = scale J_r^-1(phi)`` from ``par[k, o:]`` (:func:`_log_quaternion`)."""
    px, py, pz = par[k, o], par[k, o + 1], par[k, o + 2]
    cj = scale * par[k, o + 4]
    e = scale * (1 - par[k, o + 4] * par[k, o + 3])
    h = 0.5 * scale
    M[r0, c0], M[r0, c0 + 1], M[r0, c0 + 2] = (
        e + cj * px * px,
        cj * px * py - h * pz,
        cj * px * pz + h * py,
    )
    M[r0 + 1, c0], M[r0 + 1, c0 + 1], M[r0 + 1, c0 + 2] = (
        cj * py * px + h * pz,
        e + cj * py * py,
        cj * py * pz - h * px,
    )
    M[r0 + 2, c0], M[r0 + 2, c0 + 1], M[r0 + 2, c0 + 2] = (
        cj * pz * px - h * py,
        cj * pz * py + h * px,
        e + cj * pz * pz,
    )


# ---- 3x3 matrices as row-major 9-tuples (kept in registers, not in memory) ---------------


@_jit
def _mul(a, b):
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


@_jit
def _atb(a, b):
    """``a^T b``."""
    return (
        a[0] * b[0] + a[3] * b[3] + a[6] * b[6],
        a[0] * b[1] + a[3] * b[4] + a[6] * b[7],
        a[0] * b[2] + a[3] * b[5] + a[6] * b[8],
        a[1] * b[0] + a[4] * b[3] + a[7] * b[6],
        a[1] * b[1] + a[4] * b[4] + a[7] * b[7],
        a[1] * b[2] + a[4] * b[5] + a[7] * b[8],
        a[2] * b[0] + a[5] * b[3] + a[8] * b[6],
        a[2] * b[1] + a[5] * b[4] + a[8] * b[7],
        a[2] * b[2] + a[5] * b[5] + a[8] * b[8],
    )


@_jit
def _atv(a, x, y, z):
    """``a^T (x, y, z)``."""
    return (
        a[0] * x + a[3] * y + a[6] * z,
        a[1] * x + a[4] * y + a[7] * z,
        a[2] * x + a[5] * y + a[8] * z,
    )


@_jit
def _add(H, h, r0, c0, m, s):
    """``H[h, r0:r0+3, c0:c0+3] += s m``."""
    for i in range(3):
        for j in range(3):
            H[h, r0 + i, c0 + j] += s * m[3 * i + j]


@_jit
def _rotation(qx, qy, qz, qw):
    xx, yy, zz, xy, xz, yz = qx * qx, qy * qy, qz * qz, qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    )  # fmt: skip


@_jit
def _se3_jr_inv(par, k):
    """``(K, L)`` of ``J_r^-1(r) = [[K, L], [0, K]]`` for the residual ``r = par[k, :6]``:
    ``K = J_r^-1(phi)``, ``L = -K Q(-rho, -phi) K`` (Barfoot's ``Q``, as ``soa._q_matrix``)."""
    px, py, pz = par[k, 3], par[k, 4], par[k, 5]
    t2, cj = par[k, 6], par[k, 7]
    e = 1 - cj * t2
    K = (
        e + cj * px * px, cj * px * py - 0.5 * pz, cj * px * pz + 0.5 * py,
        cj * py * px + 0.5 * pz, e + cj * py * py, cj * py * pz - 0.5 * px,
        cj * pz * px - 0.5 * py, cj * pz * py + 0.5 * px, e + cj * pz * pz,
    )  # fmt: skip
    if t2 < _SMALL2:
        c1 = _B0 + t2 * (_B1 + t2 * (_B2 + t2 * _B3))
        c2 = _D0 + t2 * (_D1 + t2 * (_D2 + t2 * _D3))
        c3 = _E0 + t2 * (_E1 + t2 * (_E2 + t2 * _E3))
    else:
        theta = math.sqrt(t2)
        sin, cos = par[k, 8], par[k, 9]
        s4 = t2 * t2
        c1 = (theta - sin) / (theta * t2)
        c2 = (0.5 * t2 + cos - 1) / s4
        c3 = (2 * theta - 3 * sin + theta * cos) / (2 * s4 * theta)
    rx, ry, rz = -par[k, 0], -par[k, 1], -par[k, 2]  # rho' = -rho, phi' = -phi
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
    L = _mul(K, _mul(Q, K))
    return K, (-L[0], -L[1], -L[2], -L[3], -L[4], -L[5], -L[6], -L[7], -L[8])


@_jit
def _linearize_se3(X, w, par, D, A, g):
    """The ``"se3"`` part of :func:`_linearize`, with the block structure of its Jacobians.

    ``dr/dC = [[K, L], [0, K]]``; for an edge, with ``S = C^-1 A``, ``dr/dA = -J_r^-1 Ad(S)
    = -[[P, Mp], [0, P]]``, ``P = K R_S``, ``Mp = (K t_S^ + L) R_S``. The weights are ``w1``
    on the three translation and ``w2`` on the three rotation residuals (as
    :class:`PoseGraph` builds them); ``u = w r``. Only the upper-right 3x3 block of each
    diagonal ``D`` block is written (the caller mirrors it).
    """
    N = X.shape[0]
    F = par.shape[0]
    for f in range(F):
        ci = f if f < N else f - N + 1
        K, L = _se3_jr_inv(par, f)
        w1, w2 = w[f, 0], w[f, 3]
        u0, u1, u2 = w[f, 0] * par[f, 0], w[f, 1] * par[f, 1], w[f, 2] * par[f, 2]
        u3, u4, u5 = w[f, 3] * par[f, 3], w[f, 4] * par[f, 4], w[f, 5] * par[f, 5]
        KK = _atb(K, K)
        _add(D, ci, 0, 0, KK, w1)
        _add(D, ci, 0, 3, _atb(K, L), w1)
        _add(D, ci, 3, 3, _atb(L, L), w1)
        _add(D, ci, 3, 3, KK, w2)
        kt, lt, kr = _atv(K, u0, u1, u2), _atv(L, u0, u1, u2), _atv(K, u3, u4, u5)
        for i in range(3):
            g[ci, i] += kt[i]
            g[ci, 3 + i] += lt[i] + kr[i]
        if f < N:
            continue
        ai = f - N
        iqx, iqy, iqz, iqw = -X[ci, 3], -X[ci, 4], -X[ci, 5], X[ci, 6]
        dx, dy, dz = X[ci, 0] - X[ai, 0], X[ci, 1] - X[ai, 1], X[ci, 2] - X[ai, 2]
        sx, sy, sz = _qrot(iqx, iqy, iqz, iqw, dx, dy, dz)
        sx, sy, sz = -sx, -sy, -sz  # t_S
        R = _rotation(*_qmul(iqx, iqy, iqz, iqw, X[ai, 3], X[ai, 4], X[ai, 5], X[ai, 6]))
        M = (
            K[1] * sz - K[2] * sy + L[0], K[2] * sx - K[0] * sz + L[1], K[0] * sy - K[1] * sx + L[2],
            K[4] * sz - K[5] * sy + L[3], K[5] * sx - K[3] * sz + L[4], K[3] * sy - K[4] * sx + L[5],
            K[7] * sz - K[8] * sy + L[6], K[8] * sx - K[6] * sz + L[7], K[6] * sy - K[7] * sx + L[8],
        )  # fmt: skip
        P, Mp = _mul(K, R), _mul(M, R)
        PP = _atb(P, P)
        _add(D, ai, 0, 0, PP, w1)
        _add(D, ai, 0, 3, _atb(P, Mp), w1)
        _add(D, ai, 3, 3, _atb(Mp, Mp), w1)
        _add(D, ai, 3, 3, PP, w2)
        # H_ca = Jc^T W dr/dA = -[[w1 K^T P, w1 K^T Mp], [w1 L^T P, w1 L^T Mp + w2 K^T P]].
        KP = _atb(K, P)
        _add(A, ci, 0, 0, KP, -w1)
        _add(A, ci, 0, 3, _atb(K, Mp), -w1)
        _add(A, ci, 3, 0, _atb(L, P), -w1)
        _add(A, ci, 3, 3, _atb(L, Mp), -w1)
        _add(A, ci, 3, 3, KP, -w2)
        pt, mt, pr = _atv(P, u0, u1, u2), _atv(Mp, u0, u1, u2), _atv(P, u3, u4, u5)
        for i in range(3):
            g[ai, i] -= pt[i]
            g[ai, 3 + i] -= mt[i] + pr[i]


# ---- one window: evaluation, linearization, normal equations, solve -----------------------


PAR = 26  # per-factor values an evaluation keeps for the linearization


@_jit
def _evaluate(model, X, Z, Zi, w, c, par):
    """Cost at node poses ``X`` ``(N, 7)``; fills ``par`` ``(F, PAR)`` for :func:`_linearize`.

    Factors: ``N`` priors (``A = I``, ``C = X[k]``, ``Z[k]``), then edges ``(k, k+1)``
    (``Z[N + k]``); ``Zi = Z^-1``, ``w`` ``(F, 6)``. ``par[f]``: ``"se3"``: ``rho`` then the
    :func:`_log_quaternion` block of ``phi`` at 3; ``"paper"``: ``r`` ``(6)``,
    ``sqrt(r^2 + c^2)`` ``(6)``, the blocks of ``phi_C`` at 12 and ``phi_AZ`` at 19.
    """
    N = X.shape[0]
    F = Z.shape[0]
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
                qx, qy, qz, qw = _qmul(zqx, zqy, zqz, zqw, -X[a, 3], -X[a, 4], -X[a, 5], X[a, 6])
                dx, dy, dz = cx - X[a, 0], cy - X[a, 1], cz - X[a, 2]
            ex, ey, ez = _qrot(qx, qy, qz, qw, dx, dy, dz)
            tx, ty, tz = ex + Zi[f, 0], ey + Zi[f, 1], ez + Zi[f, 2]
            eqx, eqy, eqz, eqw = _qmul(qx, qy, qz, qw, cqx, cqy, cqz, cqw)
            _log_quaternion(eqx, eqy, eqz, eqw, par, f, 3)
            px, py, pz, cj = par[f, 3], par[f, 4], par[f, 5], par[f, 7]
            ax, ay, az = py * tz - pz * ty, pz * tx - px * tz, px * ty - py * tx  # phi x t
            bx, by, bz = py * az - pz * ay, pz * ax - px * az, px * ay - py * ax
            par[f, 0] = tx - 0.5 * ax + cj * bx
            par[f, 1] = ty - 0.5 * ay + cj * by
            par[f, 2] = tz - 0.5 * az + cj * bz
            for j in range(3):
                cost += 0.5 * w[f, j] * par[f, j] * par[f, j]
                cost += 0.5 * w[f, 3 + j] * par[f, 3 + j] * par[f, 3 + j]
        else:
            if f < N:
                tx, ty, tz = Z[f, 0], Z[f, 1], Z[f, 2]
                qx, qy, qz, qw = Z[f, 3], Z[f, 4], Z[f, 5], Z[f, 6]
            else:
                a = f - N
                aqx, aqy, aqz, aqw = X[a, 3], X[a, 4], X[a, 5], X[a, 6]
                sx, sy, sz = _qrot(aqx, aqy, aqz, aqw, Z[f, 0], Z[f, 1], Z[f, 2])
                tx, ty, tz = X[a, 0] + sx, X[a, 1] + sy, X[a, 2] + sz
                qx, qy, qz, qw = _qmul(aqx, aqy, aqz, aqw, Z[f, 3], Z[f, 4], Z[f, 5], Z[f, 6])
            _log_quaternion(cqx, cqy, cqz, cqw, par, f, 12)
            _log_quaternion(qx, qy, qz, qw, par, f, 19)
            par[f, 0], par[f, 1], par[f, 2] = cx - tx, cy - ty, cz - tz
            for j in range(3):
                par[f, 3 + j] = 0.5 * (par[f, 12 + j] - par[f, 19 + j])
            for j in range(6):
                root = math.sqrt(par[f, j] * par[f, j] + c * c)
                par[f, 6 + j] = root
                cost += w[f, j] * (root - c)
    return cost


@_jit
def _jtwj(Ja, Jb, w, WB, H, h, symmetric):
    """``H[h] += Ja^T diag(w) Jb`` for Jacobians ``[[K1, L], [0, K2]]`` (bottom-left unread).

    ``symmetric`` (``Ja is Jb``): the bottom-left block of ``H[h]`` is left for the caller
    to mirror.
    """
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


@_jit
def _jtu(J, u, g, h):
    """``g[h] += J^T u`` for a Jacobian ``[[K1, L], [0, K2]]``."""
    for i in range(3):
        g[h, i] += J[0, i] * u[0] + J[1, i] * u[1] + J[2, i] * u[2]
    for i in range(3, 6):
        acc = 0.0
        for k in range(6):
            acc += J[k, i] * u[k]
        g[h, i] += acc


@_jit
def _diag_jtwj(J, w, dm, h):
    """``dm[h] += diag(J^T diag(w) J)``."""
    for i in range(3):
        dm[h, i] += J[0, i] * J[0, i] * w[0] + J[1, i] * J[1, i] * w[1] + J[2, i] * J[2, i] * w[2]
    for i in range(3, 6):
        acc = 0.0
        for k in range(6):
            acc += J[k, i] * J[k, i] * w[k]
        dm[h, i] += acc


@_jit
def _linearize_paper(X, Z, w, c, par, D, A, g, dm, ws, vs):
    """The ``"paper"`` part of :func:`_linearize`: ``H = J^T diag(w rho'') J``, gradient
    ``J^T (w rho')``, damping diagonal ``diag(J^T diag(w rho' / r) J)`` (IRLS weights)."""
    N = X.shape[0]
    F = Z.shape[0]
    Jc, Ja, WB, R, M = ws[0], ws[1], ws[2], ws[3], ws[4]
    u, hw, dw = vs[0], vs[1], vs[2]
    for f in range(F):
        ci = f if f < N else f - N + 1
        ai = f - N
        for j in range(6):
            root = par[f, 6 + j]
            u[j] = w[f, j] * par[f, j] / root
            hw[j] = w[f, j] * (c * c) / (root * root * root)
            dw[j] = w[f, j] / root
        # dr/dC = [[R_C, 0], [0, J_r^-1(phi_C) / 2]].
        _rotation_matrix(X[ci, 3], X[ci, 4], X[ci, 5], X[ci, 6], R)
        for i in range(3):
            for j in range(3):
                Jc[i, j] = R[i, j]
                Jc[i, 3 + j] = 0.0
        _jr_inv_so3(par, f, 12, Jc, 3, 3, 0.5)
        _jtwj(Jc, Jc, hw, WB, D, ci, True)
        _jtu(Jc, u, g, ci)
        _diag_jtwj(Jc, dw, dm, ci)
        if f < N:
            continue
        # dr/dA = [[-R_A, R_A t_Z^], [0, -J_r^-1(phi_AZ) R_Z^T / 2]].
        _rotation_matrix(X[ai, 3], X[ai, 4], X[ai, 5], X[ai, 6], R)
        zx, zy, zz = Z[f, 0], Z[f, 1], Z[f, 2]
        for i in range(3):
            r0, r1, r2 = R[i, 0], R[i, 1], R[i, 2]
            Ja[i, 0], Ja[i, 1], Ja[i, 2] = -r0, -r1, -r2
            Ja[i, 3] = r1 * zz - r2 * zy
            Ja[i, 4] = r2 * zx - r0 * zz
            Ja[i, 5] = r0 * zy - r1 * zx
        _jr_inv_so3(par, f, 19, M, 0, 0, 0.5)
        _rotation_matrix(Z[f, 3], Z[f, 4], Z[f, 5], Z[f, 6], R)
        for i in range(3):
            for j in range(3):
                Ja[3 + i, 3 + j] = -(M[i, 0] * R[j, 0] + M[i, 1] * R[j, 1] + M[i, 2] * R[j, 2])
        _jtwj(Ja, Ja, hw, WB, D, ai, True)
        _jtwj(Jc, Ja, hw, WB, A, ci, False)
        _jtu(Ja, u, g, ai)
        _diag_jtwj(Ja, dw, dm, ai)


@_jit
def _linearize(model, X, Z, w, c, par, D, A, g, dm, ws, vs):
    """Normal equations at the evaluated ``X``: ``D``, ``A`` ``(N, 6, 6)`` (``A[i] = H[i, i-1]``),
    gradient ``g`` and damping diagonal ``dm`` ``(N, 6)`` (``diag(D)`` for ``"se3"``)."""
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


@_jit
def _solve(D, A, g, dm, lam, Lc, V, v, x, S):
    """``x`` ``(N, 6)`` solving ``(H + lam diag(max(dm, tiny))) x = -g``, ``H`` block tridiagonal.

    Block Cholesky: ``S_i = D_i - V_i^T V_i`` with ``V_i = L_{i-1}^-1 A_i^T``, ``L_i L_i^T = S_i``.
    ``Lc[i]`` holds the factor, its diagonal replaced by the reciprocal (NaN where ``S_i`` is
    not positive definite, which then rejects the step).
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
            S[r, r] += lam * max(dm[i, r], _TINY)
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


@_jit
def _window(model, Z, w, c, X, max_iterations, tol, step_tol, resolution, hist, work):
    """Levenberg-Marquardt on one window, ``X`` ``(N, 7)`` updated in place.

    Returns ``(cost, iterations, status)``; ``hist[k]`` is the cost after ``k`` iterations.
    The rules are those of :func:`.lm.levenberg_marquardt`, line by line; ``work``:
    scratch from :func:`_solve_windows` (allocated once per call, reused by every window).
    """
    N = X.shape[0]
    F = Z.shape[0]
    par, par_new, Zi, X_new, D, A, Lc, V, g, dm, v, x, S, ws, vs = work
    for f in range(F):  # Z^-1 = (-R^T t, q^-1)
        qx, qy, qz, qw = -Z[f, 3], -Z[f, 4], -Z[f, 5], Z[f, 6]
        tx, ty, tz = _qrot(qx, qy, qz, qw, Z[f, 0], Z[f, 1], Z[f, 2])
        Zi[f, 0], Zi[f, 1], Zi[f, 2] = -tx, -ty, -tz
        Zi[f, 3], Zi[f, 4], Zi[f, 5], Zi[f, 6] = qx, qy, qz, qw
    cost = _evaluate(model, X, Z, Zi, w, c, par)
    _linearize(model, X, Z, w, c, par, D, A, g, dm, ws, vs)
    status = CONVERGED if cost == 0 else RUNNING
    lam, nu = LAMBDA_INIT, 2.0
    hist[0] = cost
    iterations = 0
    for _ in range(max_iterations):
        if status != RUNNING:
            break
        _solve(D, A, g, dm, lam, Lc, V, v, x, S)
        gd, dmd, largest, finite = 0.0, 0.0, 0.0, True
        for i in range(N):
            for j in range(6):
                gd += g[i, j] * x[i, j]
                dmd += dm[i, j] * x[i, j] * x[i, j]
                largest = max(largest, abs(x[i, j]))
                finite = finite and not math.isnan(x[i, j])
            _retract(X, i, x, X_new)
        predicted = 0.5 * (lam * dmd - gd)
        cost_new = _evaluate(model, X_new, Z, Zi, w, c, par_new)
        change = cost - cost_new
        noise = resolution * cost
        accept = (cost_new < cost) or ((cost_new <= cost + noise) and (lam <= 1))
        flat = abs(change) <= noise
        small_step = finite and largest <= step_tol  # a NaN step is never small (torch: amax)
        if small_step and (flat or (accept and (change <= tol * cost or cost_new == 0))):
            status = CONVERGED
        iterations += 1
        if accept:
            X[:] = X_new
            cost = cost_new
            par, par_new = par_new, par
            if status == RUNNING:
                _linearize(model, X, Z, w, c, par, D, A, g, dm, ws, vs)
            gain = change / max(predicted, _TINY)
            shrink = max(1 - (2 * gain - 1) ** 3, 1 / 3)
            lam = max(lam * shrink, LAMBDA_MIN)
            nu = 2.0
        else:
            lam *= nu
            nu *= 2
        hist[iterations] = cost
        if status == RUNNING and lam > LAMBDA_MAX:
            status = DAMPING_LIMIT
    if status == RUNNING:
        status = ITERATION_LIMIT
    return cost, iterations, status


@_jit
def _solve_windows(
    model, Z, w, c, X, max_iterations, tol, step_tol, resolution, cost, iters, status, hist
):
    N, F = X.shape[1], Z.shape[1]
    # par, par_new, Zi, X_new, D, A, Lc, V, g, dm, v, x, S, 6x6 scratch, 6-vector scratch
    work = (
        np.empty((F, PAR)),
        np.empty((F, PAR)),
        np.empty((F, 7)),
        np.empty((N, 7)),
        np.empty((N, 6, 6)),
        np.empty((N, 6, 6)),
        np.empty((N, 6, 6)),
        np.empty((N, 6, 6)),
        np.empty((N, 6)),
        np.empty((N, 6)),
        np.empty((N, 6)),
        np.empty((N, 6)),
        np.empty((6, 6)),
        np.empty((5, 6, 6)),
        np.empty((3, 6)),
    )
    for b in range(X.shape[0]):
        cost[b], iters[b], status[b] = _window(
            model, Z[b], w, c, X[b], max_iterations, tol, step_tol, resolution, hist[b], work
        )


def solve_windows(
    model: str,
    Z: np.ndarray,
    w: np.ndarray,
    smoothing: float,
    X: np.ndarray,
    max_iterations: int,
    tol: float,
    step_tol: float,
    resolution: float,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Solve ``B`` chain windows in place (``threads > 1``: slices of the batch in parallel).

    Args:
        model: ``"se3"`` or ``"paper"``.
        Z: ``(B, 2N - 1, 7)`` float64 measurements, the ``N`` priors then the ``N - 1`` edges.
        w: ``(2N - 1, 6)`` weights per factor (edges already times ``alpha``), equal within
            the translation and within the rotation triple (as :class:`PoseGraph` builds them;
            the ``"se3"`` linearization relies on it).
        smoothing: Charbonnier ``c`` of ``"paper"``.
        X: ``(B, N, 7)`` float64 initial poses, overwritten with the result.
        max_iterations, tol, step_tol: as :meth:`PoseGraph.optimize`.
        resolution: relative floating-point resolution of the cost (as :mod:`.lm`).

    Returns:
        ``cost`` ``(B,)``, ``iterations`` and ``status`` ``(B,)`` int64, and the per-window
        cost history ``(B, max_iterations + 1)`` (entries after a window stopped are unset).
    """
    B = X.shape[0]
    cost = np.empty(B)
    iters = np.empty(B, dtype=np.int64)
    status = np.empty(B, dtype=np.int64)
    hist = np.empty((B, max_iterations + 1))
    settings = (int(max_iterations), float(tol), float(step_tol), float(resolution))
    code, c = MODEL_CODES[model], float(smoothing)

    def run(lo: int, hi: int) -> None:
        if model == "se3":  # full chunks of short windows go to the SIMD kernel
            from geoloc.geometry.posegraph import lanes  # it imports this module

            while X.shape[1] <= lanes.MAX_NODES and hi - lo >= lanes.CH:
                end = lo + lanes.CH
                lanes.solve_chunk(
                    Z[lo:end], w, X[lo:end], *settings, cost[lo:end], iters[lo:end],
                    status[lo:end], hist[lo:end],
                )  # fmt: skip
                lo = end
        if hi > lo:
            _solve_windows(
                code, Z[lo:hi], w, c, X[lo:hi], *settings, cost[lo:hi], iters[lo:hi],
                status[lo:hi], hist[lo:hi],
            )  # fmt: skip

    threads = max(1, min(int(threads), B))
    if threads == 1:
        run(0, B)
    else:
        bounds = np.linspace(0, B, threads + 1).astype(int)
        with ThreadPoolExecutor(threads) as pool:
            for job in [pool.submit(run, lo, hi) for lo, hi in itertools.pairwise(bounds)]:
                job.result()
    return cost, iters, status, hist


def optimize_chains(
    model: str,
    Z: torch.Tensor,
    w: torch.Tensor,
    smoothing: float,
    X0: torch.Tensor,
    max_iterations: int,
    tol: float,
    step_tol: float,
    resolution: float,
    threads: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`solve_windows` on torch tensors (CPU, no gradient), results in ``X0``'s dtype.

    Args:
        Z: ``(B, 2N - 1, 7)`` priors then edges; ``w``: ``(2N - 1, 6)``; ``X0``: ``(B, N, 7)``.

    Returns:
        Poses ``(B, N, 7)``, cost ``(B,)``, iterations and status codes ``(B,)`` int64, and
        the cost history ``(T + 1, B)``, ``T`` the most iterations of any window (a window's
        entries after it stopped repeat its final cost, as in the torch path).
    """
    dtype = X0.dtype
    X = np.array(X0.detach().to(torch.float64).numpy(), order="C")  # a copy: solved in place
    Zn = Z.detach().to(torch.float64).contiguous().numpy()
    wn = w.detach().to(torch.float64).contiguous().numpy()
    cost, iters, status, hist = solve_windows(
        model, Zn, wn, smoothing, X, max_iterations, tol, step_tol, resolution, threads
    )
    T = int(iters.max()) if iters.size else 0
    hist = hist[:, : T + 1]
    hist = np.where(np.arange(T + 1)[None, :] > iters[:, None], cost[:, None], hist)
    return (
        torch.from_numpy(X).to(dtype),
        torch.from_numpy(cost).to(dtype),
        torch.from_numpy(iters),
        torch.from_numpy(status),
        torch.from_numpy(np.ascontiguousarray(hist.T)).to(dtype),
    )


def compile_kernel() -> float:
    """Compile the kernel (or load it from numba's cache) by solving a tiny problem; seconds."""
    from geoloc.geometry.posegraph.lanes import CH

    start = time.perf_counter()
    for model, B in (("se3", CH + 1), ("paper", 1)):  # se3: the SIMD kernel and the scalar one
        Z = np.zeros((B, 3, 7))
        Z[..., 6] = 1.0
        solve_windows(model, Z, np.ones((3, 6)), 1e-3, Z[:, :2].copy(), 2, 0.0, 1.0, 0.0)
    return time.perf_counter() - start
