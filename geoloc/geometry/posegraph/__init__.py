"""Differentiable, batched pose graph optimization over chains (paper eq. (4); GTSAM's SE(3)).

Conventions, for every module here. A graph is ``B`` independent windows, each a chain of
``N`` camera-to-world poses with ``F = 2N - 1`` factors: a prior on every node (``A = I``,
``C = X_k``, measurement ``P_k``), then an edge ``(i, i+1)`` per consecutive pair (``A = X_i``,
``C = X_{i+1}``, measurement ``T_{i,i+1} = P_i^-1 P_{i+1}``). Updates are right perturbations
``X Exp(delta)``, ``delta = [rho, phi]`` (:mod:`geoloc.geometry.lie`); every Jacobian has the
block form ``[[K1, L], [0, K2]]`` of 3x3 blocks. Weights are ``(w_t, w_r)`` per factor, each
applied to the three translation and the three rotation residual components (edges times
``alpha``). The torch backend is component-first (``dim=0`` of :mod:`geoloc.geometry.lie`):
poses ``(7, N, B)``, measurements ``(7, F, B)``, weights ``(6, F, 1 or B)``, 3x3 blocks
``(3, 3, F, B)``; the compiled kernel is batch-first ``(B, N, 7)``, float64.

Models: ``"paper"`` (``r = v(C) - v(A Z)``, ``v = [t, log q]``, cost ``sum w rho(r)`` with the
Charbonnier kernel ``rho(x) = sqrt(x^2 + c^2) - c`` for ``|x|``) and ``"se3"``
(``r = Log(Z^-1 A^-1 C)``, cost ``0.5 sum w r^2``: GTSAM's ``PriorFactorPose3`` +
``BetweenFactorPose3``).

Modules, one job each: :mod:`.graph` (:class:`PoseGraph`, input checks, the result record,
the choice of backend), :mod:`.robust` (Huber and Cauchy kernels on the priors); the torch
backend: :mod:`.residuals` (residuals and analytic Jacobians), :mod:`.blocksolve` (block
tridiagonal normal equations), :mod:`.lm` (batched Levenberg-Marquardt); the compiled CPU
backend (numba, imported on first use): :mod:`.fused` (scalar SE(3) and block primitives, one
LM solve per window). docs/posegraph.md has the long form.
"""

from geoloc.geometry.posegraph.graph import ConvergenceWarning, PoseGraph, PoseGraphResult

__all__ = ["ConvergenceWarning", "PoseGraph", "PoseGraphResult"]
