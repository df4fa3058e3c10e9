"""Compiled primitives of :mod:`.fused`: scalar SE(3) algebra and the block solve (numba).

The scalar counterpart of :mod:`geoloc.geometry.lie` and :mod:`geoloc.geometry.quaternion`,
with their conventions, series thresholds and coefficients. 3x3 matrices are row-major
9-tuples, which numba keeps in registers (faster than scratch arrays).

Which function to use: :func:`jit` to compile with the kernel's settings, then the primitives
of ``__all__``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeVar, cast

import numpy as np
import numpy.typing as npt
from numba import njit

from geoloc.geometry.lie import (
    JR_INV_SERIES,
    ONE_MINUS_COS_SERIES,
    Q2_SERIES,
    Q3_SERIES,
    SERIES_ANGLE,
    THETA_MINUS_SIN_SERIES,
)

__all__ = [
    "TINY",
    "Array",
    "Mat3",
    "atb",
    "atv",
    "compose_exp",
    "jit",
    "jr_inv_se3",
    "jr_inv_so3",
    "mul",
    "qmul",
    "qrot",
    "rotation",
    "so3_log",
    "solve_damped_block_tridiagonal",
]

Array = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Mat3 = tuple[float, float, float, float, float, float, float, float, float]
_Fn = TypeVar("_Fn", bound=Callable[..., object])

SMALL_ANGLE2 = SERIES_ANGLE**2  # below this theta^2 the series replace the closed forms
EPS = float(np.finfo(np.float64).eps)
TINY = float(np.finfo(np.float64).tiny)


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
