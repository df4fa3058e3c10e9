"""Differentiable, batched pose graph optimization (paper eq. (4); GTSAM-identical ``"se3"``).

Modules, one job each: :mod:`.residuals` (the two residual models and their analytic
Jacobians, on the algebra of :mod:`geoloc.geometry.lie`), :mod:`.blocksolve` (block
tridiagonal normal equations; two-sided elimination, cyclic reduction), :mod:`.lm` (the
batched Levenberg-Marquardt loop), :mod:`.graph` (:class:`PoseGraph`, input checks, the result
record, the choice of backend), :mod:`.weights` (per-factor weight arguments),
:mod:`.robust` (Huber and Cauchy kernels on the priors), :mod:`.fused` (the compiled CPU kernel for plain chains,
one window at a time; numba, imported on first use) and :mod:`.kernels_se3` (its compiled
SE(3) and block primitives). docs/posegraph.md has the long form.
"""

from geoloc.geometry.posegraph.graph import ConvergenceWarning, PoseGraph, PoseGraphResult

__all__ = ["ConvergenceWarning", "PoseGraph", "PoseGraphResult"]
