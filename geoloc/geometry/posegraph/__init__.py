"""Differentiable, batched pose graph optimization (paper eq. (4); GTSAM-identical ``"se3"``).

Modules, one job each: :mod:`.residuals` (the two residual models and their analytic
Jacobians), :mod:`.blocksolve` (block tridiagonal normal equations; two-sided elimination,
cyclic reduction), :mod:`.lm` (the batched Levenberg-Marquardt loop), :mod:`.graph`
(:class:`PoseGraph`, input checks, the result record, backend choice), :mod:`.fused` (the
compiled CPU kernel for plain chains; numba, imported on first use), :mod:`.lanes` (its
``"se3"`` solve for 128 windows at once, SIMD across windows). docs/posegraph.md has
the long form.
"""

from geoloc.geometry.posegraph.graph import ConvergenceWarning, PoseGraph, PoseGraphResult

__all__ = ["ConvergenceWarning", "PoseGraph", "PoseGraphResult"]
