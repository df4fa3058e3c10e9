"""The ``"se3"`` kernel of :mod:`.fused` for :data:`CH` windows at once, SIMD across windows.

Same problem, formulas and LM rules as :mod:`.fused` (and therefore :mod:`.lm`); only the
memory layout differs. Every per-window quantity of a chunk of :data:`CH` windows is stored
"lanes last" in flat float64 arrays: element ``k`` of window ``m`` at ``k * CH + m``, with
``CH`` a compile-time constant. Written that way, each loop over the lanes touches
addresses whose distances LLVM can prove, and it turns the loop into AVX/AVX-512
instructions wherever the body allows (``atan2``, ``sin`` and ``cos`` stay scalar calls).
Per LM iteration of 1024 windows on the machine of docs/results.md: linearization 1.4
against 1.8 ms window by window, block solve 1.0-1.15 against 1.5 ms, cost evaluation 0.3
against 0.8 ms. :func:`.fused.solve_windows` hands full chunks of ``"se3"`` windows to
:func:`solve_chunk` and the rest to the per-window kernel.

Layout of a chunk: poses ``(N, 7)``, measurements and their inverses ``(F, 7)``
(``F = 2N - 1``: priors then edges), per-factor evaluation values ``(F, NP)``
(``rho``, ``phi``, ``|phi|^2``, ``cj``, ``sin |phi|``, ``cos |phi|``), normal equations
``D, A`` ``(N, 6, 6)`` and ``g, dm`` ``(N, 6)``, each entry followed by its ``CH`` lanes.

Which function to use: :func:`solve_chunk` (through :func:`.fused.solve_windows`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from geoloc.geometry.posegraph.fused import (
    _B0,
    _B1,
    _B2,
    _B3,
    _D0,
    _D1,
    _D2,
    _D3,
    _E0,
    _E1,
    _E2,
    _E3,
    _FLAGS,
    _SMALL2,
    _TINY,
    _atb,
    _atv,
    _compose_exp,
    _mul,
    _qmul,
    _qrot,
    _rotation,
    _so3_log,
)
from geoloc.geometry.posegraph.lm import (
    CONVERGED,
    DAMPING_LIMIT,
    ITERATION_LIMIT,
    LAMBDA_INIT,
    LAMBDA_MAX,
    LAMBDA_MIN,
    RUNNING,
)

__all__ = ["CH", "MAX_NODES", "solve_chunk"]

CH = 128  # windows per chunk (lanes)
# Longer windows stay on the per-window kernel: a chunk's arrays grow as N * 36 * CH doubles
# (2.4 MB each at this bound), and past the caches the lanes stop paying off.
MAX_NODES = 64
NP = 10  # evaluation values per factor


def _jit(fn):
    return njit(cache=True, fastmath=_FLAGS, nogil=True, error_model="numpy")(fn)


@_jit
def _evaluate(X, Zi, w, N, F, par, cost):
    """Cost of every lane at poses ``X``; fills ``par`` (scalar per lane: ``atan2``)."""
    for m in range(CH):
        cost[m] = 0.0
    for f in range(F):
        ci = f if f < N else f - N + 1
        c0 = ci * 7 * CH
        z0 = f * 7 * CH
        p0 = f * NP * CH
        w1, w2 = w[f, 0], w[f, 3]
        for m in range(CH):
            cx, cy, cz = X[c0 + m], X[c0 + CH + m], X[c0 + 2 * CH + m]
            cqx, cqy, cqz, cqw = (
                X[c0 + 3 * CH + m], X[c0 + 4 * CH + m], X[c0 + 5 * CH + m], X[c0 + 6 * CH + m]
            )  # fmt: skip
            zqx, zqy, zqz, zqw = (
                Zi[z0 + 3 * CH + m], Zi[z0 + 4 * CH + m], Zi[z0 + 5 * CH + m], Zi[z0 + 6 * CH + m]
            )  # fmt: skip
            if f < N:
                qx, qy, qz, qw = zqx, zqy, zqz, zqw
                dx, dy, dz = cx, cy, cz
            else:
                a0 = (f - N) * 7 * CH
                qx, qy, qz, qw = _qmul(
                    zqx, zqy, zqz, zqw,
                    -X[a0 + 3 * CH + m], -X[a0 + 4 * CH + m], -X[a0 + 5 * CH + m],
                    X[a0 + 6 * CH + m],
                )  # fmt: skip
                dx, dy, dz = cx - X[a0 + m], cy - X[a0 + CH + m], cz - X[a0 + 2 * CH + m]
            ex, ey, ez = _qrot(qx, qy, qz, qw, dx, dy, dz)
            tx, ty, tz = ex + Zi[z0 + m], ey + Zi[z0 + CH + m], ez + Zi[z0 + 2 * CH + m]
            eqx, eqy, eqz, eqw = _qmul(qx, qy, qz, qw, cqx, cqy, cqz, cqw)
            # Log of the rotation, then rho.
            px, py, pz, t2, cj, sn, cs = _so3_log(eqx, eqy, eqz, eqw)
            ax, ay, az = py * tz - pz * ty, pz * tx - px * tz, px * ty - py * tx
            bx, by, bz = py * az - pz * ay, pz * ax - px * az, px * ay - py * ax
            rx, ry, rz = tx - 0.5 * ax + cj * bx, ty - 0.5 * ay + cj * by, tz - 0.5 * az + cj * bz
            par[p0 + m], par[p0 + CH + m], par[p0 + 2 * CH + m] = rx, ry, rz
            par[p0 + 3 * CH + m], par[p0 + 4 * CH + m], par[p0 + 5 * CH + m] = px, py, pz
            par[p0 + 6 * CH + m], par[p0 + 7 * CH + m] = t2, cj
            par[p0 + 8 * CH + m], par[p0 + 9 * CH + m] = sn, cs
            cost[m] += 0.5 * (w1 * (rx * rx + ry * ry + rz * rz) + w2 * t2)


@_jit
def _add(H, base, r0, c0, mt, s, m):
    """``H[block](r0:r0+3, c0:c0+3) += s mt`` for lane ``m`` of the 6x6 block at ``base``."""
    o = base + (r0 * 6 + c0) * CH + m  # written out: a loop would index the tuple at run time
    H[o] += s * mt[0]
    H[o + CH] += s * mt[1]
    H[o + 2 * CH] += s * mt[2]
    H[o + 6 * CH] += s * mt[3]
    H[o + 7 * CH] += s * mt[4]
    H[o + 8 * CH] += s * mt[5]
    H[o + 12 * CH] += s * mt[6]
    H[o + 13 * CH] += s * mt[7]
    H[o + 14 * CH] += s * mt[8]


@_jit
def _row9(Jw, r, m):
    o = r * CH + m
    return (
        Jw[o], Jw[o + CH], Jw[o + 2 * CH], Jw[o + 3 * CH], Jw[o + 4 * CH], Jw[o + 5 * CH],
        Jw[o + 6 * CH], Jw[o + 7 * CH], Jw[o + 8 * CH],
    )  # fmt: skip


@_jit
def _put9(Jw, r, m, t):
    o = r * CH + m
    Jw[o], Jw[o + CH], Jw[o + 2 * CH] = t[0], t[1], t[2]
    Jw[o + 3 * CH], Jw[o + 4 * CH], Jw[o + 5 * CH] = t[3], t[4], t[5]
    Jw[o + 6 * CH], Jw[o + 7 * CH], Jw[o + 8 * CH] = t[6], t[7], t[8]


@_jit
def _linearize(X, w, N, F, par, D, A, g, dm, Jw):
    """:func:`.fused._linearize_se3` for every lane, then the mirrored ``D`` and ``dm``.

    ``Jw`` holds, per factor, ``K``, ``L`` (rows 0-17) and for edges ``P``, ``Mp`` (18-35).
    """
    D[:] = 0.0
    A[:] = 0.0
    g[:] = 0.0
    for f in range(F):
        ci = f if f < N else f - N + 1
        p0 = f * NP * CH
        d0, g0 = ci * 36 * CH, ci * 6 * CH
        w1, w2 = w[f, 0], w[f, 3]
        for m in range(CH):  # K, L of J_r^-1(r) (fused._se3_jr_inv)
            px, py, pz = par[p0 + 3 * CH + m], par[p0 + 4 * CH + m], par[p0 + 5 * CH + m]
            t2, cj = par[p0 + 6 * CH + m], par[p0 + 7 * CH + m]
            e = 1 - cj * t2
            K = (
                e + cj * px * px, cj * px * py - 0.5 * pz, cj * px * pz + 0.5 * py,
                cj * py * px + 0.5 * pz, e + cj * py * py, cj * py * pz - 0.5 * px,
                cj * pz * px - 0.5 * py, cj * pz * py + 0.5 * px, e + cj * pz * pz,
            )  # fmt: skip
            theta = math.sqrt(t2)
            sin, cos = par[p0 + 8 * CH + m], par[p0 + 9 * CH + m]
            s4 = t2 * t2
            small = t2 < _SMALL2
            c1 = _B0 + t2 * (_B1 + t2 * (_B2 + t2 * _B3)) if small else (theta - sin) / (theta * t2)
            c2 = _D0 + t2 * (_D1 + t2 * (_D2 + t2 * _D3)) if small else (0.5 * t2 + cos - 1) / s4
            c3 = (
                _E0 + t2 * (_E1 + t2 * (_E2 + t2 * _E3))
                if small
                else (2 * theta - 3 * sin + theta * cos) / (2 * s4 * theta)
            )
            rx, ry, rz = -par[p0 + m], -par[p0 + CH + m], -par[p0 + 2 * CH + m]
            fx, fy, fz = -px, -py, -pz
            d = fx * rx + fy * ry + fz * rz
            ax, ay, az = fy * rz - fz * ry, fz * rx - fx * rz, fx * ry - fy * rx
            bx, by, bz = fy * az - fz * ay, fz * ax - fx * az, fx * ay - fy * ax
            gg = (c2 - c1) * d
            sx = 0.5 * rx + c2 * bx + gg * fx
            sy = 0.5 * ry + c2 * by + gg * fy
            sz = 0.5 * rz + c2 * bz + gg * fz
            ee = 2 * d * (c3 * t2 - c1)
            ux, uy, uz = c1 * rx, c1 * ry, c1 * rz
            h = -2 * c3 * d
            vx, vy, vz = ux + h * fx, uy + h * fy, uz + h * fz
            Q = (
                ux * fx + fx * vx + ee, ux * fy + fx * vy - sz, ux * fz + fx * vz + sy,
                uy * fx + fy * vx + sz, uy * fy + fy * vy + ee, uy * fz + fy * vz - sx,
                uz * fx + fz * vx - sy, uz * fy + fz * vy + sx, uz * fz + fz * vz + ee,
            )  # fmt: skip
            L = _mul(K, _mul(Q, K))
            _put9(Jw, 0, m, K)
            _put9(Jw, 9, m, (-L[0], -L[1], -L[2], -L[3], -L[4], -L[5], -L[6], -L[7], -L[8]))
        for m in range(CH):  # the C side: D[c] and g[c]
            K, L = _row9(Jw, 0, m), _row9(Jw, 9, m)
            u0, u1, u2 = w1 * par[p0 + m], w1 * par[p0 + CH + m], w1 * par[p0 + 2 * CH + m]
            u3 = w2 * par[p0 + 3 * CH + m]
            u4, u5 = w2 * par[p0 + 4 * CH + m], w2 * par[p0 + 5 * CH + m]
            KK = _atb(K, K)
            _add(D, d0, 0, 0, KK, w1, m)
            _add(D, d0, 0, 3, _atb(K, L), w1, m)
            _add(D, d0, 3, 3, _atb(L, L), w1, m)
            _add(D, d0, 3, 3, KK, w2, m)
            kt, lt, kr = _atv(K, u0, u1, u2), _atv(L, u0, u1, u2), _atv(K, u3, u4, u5)
            g[g0 + m] += kt[0]
            g[g0 + CH + m] += kt[1]
            g[g0 + 2 * CH + m] += kt[2]
            g[g0 + 3 * CH + m] += lt[0] + kr[0]
            g[g0 + 4 * CH + m] += lt[1] + kr[1]
            g[g0 + 5 * CH + m] += lt[2] + kr[2]
        if f < N:
            continue
        ai = f - N
        xa, xc = ai * 7 * CH, ci * 7 * CH
        da, ga = ai * 36 * CH, ai * 6 * CH
        for m in range(CH):  # P = K R_S, Mp = (K t_S^ + L) R_S with S = C^-1 A
            iqx, iqy, iqz = -X[xc + 3 * CH + m], -X[xc + 4 * CH + m], -X[xc + 5 * CH + m]
            iqw = X[xc + 6 * CH + m]
            dx = X[xc + m] - X[xa + m]
            dy = X[xc + CH + m] - X[xa + CH + m]
            dz = X[xc + 2 * CH + m] - X[xa + 2 * CH + m]
            sx, sy, sz = _qrot(iqx, iqy, iqz, iqw, dx, dy, dz)
            sx, sy, sz = -sx, -sy, -sz
            qx, qy, qz, qw = _qmul(
                iqx, iqy, iqz, iqw,
                X[xa + 3 * CH + m], X[xa + 4 * CH + m], X[xa + 5 * CH + m], X[xa + 6 * CH + m],
            )  # fmt: skip
            R = _rotation(qx, qy, qz, qw)
            K, L = _row9(Jw, 0, m), _row9(Jw, 9, m)
            M = (
                K[1] * sz - K[2] * sy + L[0], K[2] * sx - K[0] * sz + L[1], K[0] * sy - K[1] * sx + L[2],
                K[4] * sz - K[5] * sy + L[3], K[5] * sx - K[3] * sz + L[4], K[3] * sy - K[4] * sx + L[5],
                K[7] * sz - K[8] * sy + L[6], K[8] * sx - K[6] * sz + L[7], K[6] * sy - K[7] * sx + L[8],
            )  # fmt: skip
            _put9(Jw, 18, m, _mul(K, R))
            _put9(Jw, 27, m, _mul(M, R))
        for m in range(CH):  # the A side: D[a] and g[a]
            P, Mp = _row9(Jw, 18, m), _row9(Jw, 27, m)
            u0, u1, u2 = w1 * par[p0 + m], w1 * par[p0 + CH + m], w1 * par[p0 + 2 * CH + m]
            u3 = w2 * par[p0 + 3 * CH + m]
            u4, u5 = w2 * par[p0 + 4 * CH + m], w2 * par[p0 + 5 * CH + m]
            PP = _atb(P, P)
            _add(D, da, 0, 0, PP, w1, m)
            _add(D, da, 0, 3, _atb(P, Mp), w1, m)
            _add(D, da, 3, 3, _atb(Mp, Mp), w1, m)
            _add(D, da, 3, 3, PP, w2, m)
            pt, mt, pr = _atv(P, u0, u1, u2), _atv(Mp, u0, u1, u2), _atv(P, u3, u4, u5)
            g[ga + m] -= pt[0]
            g[ga + CH + m] -= pt[1]
            g[ga + 2 * CH + m] -= pt[2]
            g[ga + 3 * CH + m] -= mt[0] + pr[0]
            g[ga + 4 * CH + m] -= mt[1] + pr[1]
            g[ga + 5 * CH + m] -= mt[2] + pr[2]
        for m in range(CH):  # H_ca into A[c]
            K, L = _row9(Jw, 0, m), _row9(Jw, 9, m)
            P, Mp = _row9(Jw, 18, m), _row9(Jw, 27, m)
            KP = _atb(K, P)
            _add(A, d0, 0, 0, KP, -w1, m)
            _add(A, d0, 0, 3, _atb(K, Mp), -w1, m)
            _add(A, d0, 3, 0, _atb(L, P), -w1, m)
            _add(A, d0, 3, 3, _atb(L, Mp), -w1, m)
            _add(A, d0, 3, 3, KP, -w2, m)
    for i in range(N):
        for r in range(3, 6):
            for s in range(3):
                lo, up = (i * 36 + r * 6 + s) * CH, (i * 36 + s * 6 + r) * CH
                for m in range(CH):
                    D[lo + m] = D[up + m]
        for j in range(6):
            o, dd = (i * 6 + j) * CH, (i * 36 + j * 7) * CH
            for m in range(CH):
                dm[o + m] = D[dd + m]


@_jit
def _solve(D, A, g, dm, lam, N, Lc, V, v, x, S):
    """:func:`.fused._solve` (block Cholesky) for every lane."""
    for i in range(N):
        b36, b6 = i * 36 * CH, i * 6 * CH
        for r in range(6):
            for s in range(r + 1):
                o = (r * 6 + s) * CH
                for m in range(CH):
                    S[o + m] = D[b36 + o + m]
                if i > 0:
                    for k in range(6):
                        vr, vs = b36 + (k * 6 + r) * CH, b36 + (k * 6 + s) * CH
                        for m in range(CH):
                            S[o + m] -= V[vr + m] * V[vs + m]
            o = (r * 6 + r) * CH
            for m in range(CH):
                S[o + m] += lam[m] * max(dm[b6 + r * CH + m], _TINY)
        for j in range(6):
            jj = b36 + (j * 6 + j) * CH
            for m in range(CH):
                Lc[jj + m] = S[(j * 6 + j) * CH + m]
            for k in range(j):
                jk = b36 + (j * 6 + k) * CH
                for m in range(CH):
                    Lc[jj + m] -= Lc[jk + m] * Lc[jk + m]
            for m in range(CH):
                Lc[jj + m] = 1.0 / math.sqrt(Lc[jj + m])
            for r in range(j + 1, 6):
                rj = b36 + (r * 6 + j) * CH
                for m in range(CH):
                    Lc[rj + m] = S[(r * 6 + j) * CH + m]
                for k in range(j):
                    rk, jk = b36 + (r * 6 + k) * CH, b36 + (j * 6 + k) * CH
                    for m in range(CH):
                        Lc[rj + m] -= Lc[rk + m] * Lc[jk + m]
                for m in range(CH):
                    Lc[rj + m] *= Lc[jj + m]
        for r in range(6):
            o = b6 + r * CH
            for m in range(CH):
                v[o + m] = -g[o + m]
            if i > 0:
                for k in range(6):
                    vk, pk = b36 + (k * 6 + r) * CH, b6 - 6 * CH + k * CH
                    for m in range(CH):
                        v[o + m] -= V[vk + m] * v[pk + m]
            for k in range(r):
                rk = b36 + (r * 6 + k) * CH
                for m in range(CH):
                    v[o + m] -= Lc[rk + m] * v[b6 + k * CH + m]
            rr = b36 + (r * 6 + r) * CH
            for m in range(CH):
                v[o + m] *= Lc[rr + m]
        if i + 1 < N:
            n36 = b36 + 36 * CH
            for r in range(6):
                rr = b36 + (r * 6 + r) * CH
                for col in range(6):
                    o = n36 + (r * 6 + col) * CH
                    a = n36 + (col * 6 + r) * CH
                    for m in range(CH):
                        V[o + m] = A[a + m]
                    for k in range(r):
                        rk, kc = b36 + (r * 6 + k) * CH, n36 + (k * 6 + col) * CH
                        for m in range(CH):
                            V[o + m] -= Lc[rk + m] * V[kc + m]
                    for m in range(CH):
                        V[o + m] *= Lc[rr + m]
    for i in range(N - 1, -1, -1):
        b36, b6 = i * 36 * CH, i * 6 * CH
        for r in range(5, -1, -1):
            o = b6 + r * CH
            for m in range(CH):
                x[o + m] = v[o + m]
            if i + 1 < N:
                n36, n6 = b36 + 36 * CH, b6 + 6 * CH
                for k in range(6):
                    vk = n36 + (r * 6 + k) * CH
                    for m in range(CH):
                        x[o + m] -= V[vk + m] * x[n6 + k * CH + m]
            for k in range(r + 1, 6):
                kr = b36 + (k * 6 + r) * CH
                for m in range(CH):
                    x[o + m] -= Lc[kr + m] * x[b6 + k * CH + m]
            rr = b36 + (r * 6 + r) * CH
            for m in range(CH):
                x[o + m] *= Lc[rr + m]


@_jit
def _retract(X, x, N, Xn):
    """``Xn = X Exp(x)`` for every node and lane (``fused._retract``)."""
    for i in range(N):
        xo, do = i * 7 * CH, i * 6 * CH
        for m in range(CH):
            (
                Xn[xo + m],
                Xn[xo + CH + m],
                Xn[xo + 2 * CH + m],
                Xn[xo + 3 * CH + m],
                Xn[xo + 4 * CH + m],
                Xn[xo + 5 * CH + m],
                Xn[xo + 6 * CH + m],
            ) = _compose_exp(
                X[xo + m], X[xo + CH + m], X[xo + 2 * CH + m],
                X[xo + 3 * CH + m], X[xo + 4 * CH + m], X[xo + 5 * CH + m], X[xo + 6 * CH + m],
                x[do + m], x[do + CH + m], x[do + 2 * CH + m],
                x[do + 3 * CH + m], x[do + 4 * CH + m], x[do + 5 * CH + m],
            )  # fmt: skip


@_jit
def _select(dst, src, take, n):
    """``dst[k, m] = src[k, m]`` where ``take[m]``, for ``k < n``."""
    for k in range(n):
        o = k * CH
        for m in range(CH):
            dst[o + m] = src[o + m] if take[m] else dst[o + m]


@_jit
def solve_chunk(
    Z, w, X, max_iterations, tol, step_tol, resolution, cost_out, iters, status_out, hist
):
    """Levenberg-Marquardt on ``CH`` ``"se3"`` windows ``X`` ``(CH, N, 7)``, in place.

    ``Z`` ``(CH, F, 7)``; ``cost_out``, ``iters``, ``status_out`` ``(CH,)`` receive the final
    cost, iterations and status; ``hist`` ``(CH, max_iterations + 1)`` the cost after each
    iteration. Each lane follows the rules of
    :func:`.fused._window` (:func:`.lm.levenberg_marquardt`); all lanes are computed in every
    iteration, and a lane's new estimate and normal equations are taken only where it is
    running and accepts its step.
    """
    N, F = X.shape[1], Z.shape[1]
    Xl, Xn, Zi = np.empty(N * 7 * CH), np.empty(N * 7 * CH), np.empty(F * 7 * CH)
    par, par_new = np.empty(F * NP * CH), np.empty(F * NP * CH)
    D, A = np.empty(N * 36 * CH), np.empty(N * 36 * CH)
    Lc, V = np.empty(N * 36 * CH), np.empty(N * 36 * CH)
    Dn, An = np.empty(N * 36 * CH), np.empty(N * 36 * CH)
    g, dm, gn = np.empty(N * 6 * CH), np.empty(N * 6 * CH), np.empty(N * 6 * CH)
    dmn, v, x = np.empty(N * 6 * CH), np.empty(N * 6 * CH), np.empty(N * 6 * CH)
    S, Jw = np.empty(36 * CH), np.empty(36 * CH)
    cost, cost_new = np.empty(CH), np.empty(CH)
    lam, nu = np.full(CH, LAMBDA_INIT), np.full(CH, 2.0)
    status = np.empty(CH, dtype=np.int64)
    iterations = np.zeros(CH, dtype=np.int64)
    take = np.zeros(CH, dtype=np.bool_)
    for m in range(CH):
        for i in range(N):
            for k in range(7):
                Xl[(i * 7 + k) * CH + m] = X[m, i, k]
        for f in range(F):  # Z^-1 = (-R^T t, q^-1)
            qx, qy, qz, qw = -Z[m, f, 3], -Z[m, f, 4], -Z[m, f, 5], Z[m, f, 6]
            tx, ty, tz = _qrot(qx, qy, qz, qw, Z[m, f, 0], Z[m, f, 1], Z[m, f, 2])
            o = f * 7 * CH + m
            Zi[o], Zi[o + CH], Zi[o + 2 * CH] = -tx, -ty, -tz
            Zi[o + 3 * CH], Zi[o + 4 * CH], Zi[o + 5 * CH], Zi[o + 6 * CH] = qx, qy, qz, qw
    _evaluate(Xl, Zi, w, N, F, par, cost)
    _linearize(Xl, w, N, F, par, D, A, g, dm, Jw)
    for m in range(CH):
        status[m] = CONVERGED if cost[m] == 0 else RUNNING
        hist[m, 0] = cost[m]
    for _ in range(max_iterations):
        running = 0
        for m in range(CH):
            if status[m] == RUNNING:
                running += 1
        if running == 0:
            break
        _solve(D, A, g, dm, lam, N, Lc, V, v, x, S)
        _retract(Xl, x, N, Xn)
        _evaluate(Xn, Zi, w, N, F, par_new, cost_new)
        every = True
        for m in range(CH):
            take[m] = False
            if status[m] != RUNNING:
                every = False
                continue
            gd, dmd, largest, finite = 0.0, 0.0, 0.0, True
            for k in range(N * 6):
                xv = x[k * CH + m]
                gd += g[k * CH + m] * xv
                dmd += dm[k * CH + m] * xv * xv
                largest = max(largest, abs(xv))
                finite = finite and not math.isnan(xv)
            predicted = 0.5 * (lam[m] * dmd - gd)
            old, new = cost[m], cost_new[m]
            change = old - new
            noise = resolution * old
            accept = (new < old) or ((new <= old + noise) and (lam[m] <= 1))
            flat = abs(change) <= noise
            small_step = finite and largest <= step_tol
            if small_step and (flat or (accept and (change <= tol * old or new == 0))):
                status[m] = CONVERGED
            iterations[m] += 1
            if accept:
                cost[m] = new
                take[m] = True
                gain = change / max(predicted, _TINY)
                shrink = max(1 - (2 * gain - 1) ** 3, 1 / 3)
                lam[m] = max(lam[m] * shrink, LAMBDA_MIN)
                nu[m] = 2.0
            else:
                every = False
                lam[m] *= nu[m]
                nu[m] *= 2
            hist[m, iterations[m]] = cost[m]
            if status[m] == RUNNING and lam[m] > LAMBDA_MAX:
                status[m] = DAMPING_LIMIT
        if every:  # every lane moves: swap instead of selecting lane by lane
            Xl, Xn = Xn, Xl
            par, par_new = par_new, par
        else:
            _select(Xl, Xn, take, N * 7)
            _select(par, par_new, take, F * NP)
        relinearize = False
        for m in range(CH):
            relinearize = relinearize or (take[m] and status[m] == RUNNING)
        if not relinearize:
            continue
        if every:
            _linearize(Xl, w, N, F, par, D, A, g, dm, Jw)
        else:
            _linearize(Xl, w, N, F, par, Dn, An, gn, dmn, Jw)
            _select(D, Dn, take, N * 36)
            _select(A, An, take, N * 36)
            _select(g, gn, take, N * 6)
            _select(dm, dmn, take, N * 6)
    for m in range(CH):
        for i in range(N):
            for k in range(7):
                X[m, i, k] = Xl[(i * 7 + k) * CH + m]
        cost_out[m] = cost[m]
        iters[m] = iterations[m]
        status_out[m] = ITERATION_LIMIT if status[m] == RUNNING else status[m]
