"""``PoseGraph``: test-time pose graph optimization of batches of chains (paper eq. (4)).

The models and conventions are the package docstring's. Backends of :meth:`PoseGraph.optimize`:
``"torch"`` (batched tensor operations: CPU or CUDA, differentiable) and ``"fused"`` (the
compiled kernel of :mod:`.fused`: CPU, no gradient); ``"auto"`` (default) picks ``"fused"``
whenever it applies. Both apply the same LM rules to the same objective and fill the same
result record.

Which function to use: :class:`PoseGraph` then :meth:`PoseGraph.optimize`; :meth:`PoseGraph.cost`
to evaluate the objective at any poses.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, field

import pypose as pp
import torch

from geoloc.geometry._validate import check_finite, pose_data
from geoloc.geometry.lie import se3_inverse
from geoloc.geometry.posegraph.lm import CONVERGED, STATUS_NAMES, LMState, levenberg_marquardt
from geoloc.geometry.posegraph.residuals import Evaluation, evaluate, linearize_at
from geoloc.geometry.posegraph.robust import check_robust

__all__ = ["ConvergenceWarning", "PoseGraph", "PoseGraphResult"]

MODELS = ("paper", "se3")
BACKENDS = ("auto", "torch", "fused")
DEFAULT_SMOOTHING = 1e-3
# Quaternions further than this from unit norm are rejected, closer ones normalized.
UNIT_TOLERANCE = 1e-3
WeightsArg = tuple[float, float] | torch.Tensor


class ConvergenceWarning(RuntimeWarning):
    """Some windows of a :meth:`PoseGraph.optimize` call did not converge."""


@dataclass
class PoseGraphResult:
    """What :meth:`PoseGraph.optimize` did, per window.

    Attributes:
        iterations: ``(B,)`` int64, LM iterations (accepted or rejected steps) of each window.
        cost: ``(B,)`` final objective; ``converged``: ``(B,)`` bool.
        status: one string per window: ``"converged"`` or why not.
        cost_history: ``(T + 1, B)`` objective before the first and after every iteration.
        backend: which backend ran, ``"torch"`` or ``"fused"``.
    """

    iterations: torch.Tensor
    cost: torch.Tensor
    converged: torch.Tensor
    status: list[str] = field(default_factory=list)
    cost_history: torch.Tensor | None = None
    backend: str = "torch"

    @property
    def all_converged(self) -> bool:
        return bool(self.converged.all())


def _poses(P: pp.LieTensor, name: str, batch_shape: tuple[int, ...] | None) -> torch.Tensor:
    x = pose_data(P, name)
    if x.dim() != 3:
        raise ValueError(
            f"{name}: expected an SE3 batch of shape (B, N) (windows, poses), got "
            f"{tuple(x.shape[:-1])}; add a leading dimension for a single window"
        )
    if batch_shape is not None and tuple(x.shape[:2]) != batch_shape:
        raise ValueError(f"{name}: expected batch shape {batch_shape}, got {tuple(x.shape[:2])}")
    if x.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"{name}: expected float32 or float64, got {x.dtype}")
    check_finite(x, name)
    norm = torch.linalg.vector_norm(x[..., 3:], dim=-1)
    worst = float((norm.detach() - 1).abs().max()) if norm.numel() else 0.0
    if worst > UNIT_TOLERANCE:
        raise ValueError(
            f"{name}: quaternions must have unit norm; the worst is off by {worst:.3g}"
        )
    return torch.cat([x[..., :3], x[..., 3:] / norm[..., None]], dim=-1)


def _number(value: float, name: str, bound: str) -> float:
    """``value`` as a float, or ``ValueError`` unless it is finite and ``bound`` (">= 0", "> 0")."""
    x = float(value)
    if not (x < float("inf") and (x > 0 or (x == 0 and bound == ">= 0"))):
        raise ValueError(f"{name}: must be finite and {bound}, got {x}")
    return x


def _factor_weights(
    value: WeightsArg, name: str, shape: tuple[int, int, int], strict: bool, like: torch.Tensor
) -> torch.Tensor:
    """A weight argument as ``(1, K, 2)`` (a pair) or ``(B, K, 2)`` (a tensor broadcastable to
    ``shape``, keeping its autograd graph), in ``like``'s dtype and device; ``strict``: ``> 0``.
    """
    want = "positive" if strict else "non-negative"
    if not isinstance(value, torch.Tensor):
        try:
            pair = [float(v) for v in value]
            wt, wr = pair
        except (TypeError, ValueError):
            raise ValueError(
                f"{name}: expected a pair (w_translation, w_rotation) or a torch.Tensor of "
                f"weights, got {value!r}"
            ) from None
        for label, v in (("translation", wt), ("rotation", wr)):
            if not math.isfinite(v):
                raise ValueError(f"{name}: {label} weight must be finite, got {v}")
            if v < 0 or (strict and v == 0):
                raise ValueError(f"{name}: {label} weight must be {want}, got {v}")
        return torch.tensor(pair, dtype=like.dtype, device=like.device).expand(1, shape[1], 2)
    if value.dtype == torch.bool or value.dtype.is_complex:
        raise ValueError(f"{name}: expected real weights, got dtype {value.dtype}")
    dims = tuple(value.shape)
    fits = len(dims) <= 3 and all(
        d in (1, n) for d, n in zip(dims[::-1], shape[::-1], strict=False)
    )
    if not fits:
        raise ValueError(
            f"{name}: shape {tuple(value.shape)} does not broadcast to {shape} "
            "(windows, factors, (w_translation, w_rotation))"
        )
    w = value.to(dtype=like.dtype, device=like.device).expand(shape)
    plain = w.detach()
    bad = ~torch.isfinite(plain)
    if bool(bad.any()):
        raise ValueError(
            f"{name}: {int(bad.sum())} of {plain.numel()} weights are NaN or infinite, e.g. "
            f"at index {tuple(torch.nonzero(bad)[0].tolist())}"
        )
    bad = plain <= 0 if strict else plain < 0
    if bool(bad.any()):
        at = tuple(torch.nonzero(bad)[0].tolist())
        raise ValueError(
            f"{name}: weights must be {want}; the one at index {at} is {float(plain[at])}"
        )
    return w


def _components_first(x: torch.Tensor) -> torch.Tensor:
    """Batch-first ``(B, K, 7)`` to the solver's component-first ``(7, K, B)``."""
    return x.permute(2, 1, 0).contiguous()


class PoseGraph:
    """Pose graph of ``B`` independent chains of ``N`` poses (paper eq. (4), or GTSAM's SE(3)).

    Args:
        prior: SE3 ``(B, N)`` absolute pose measurements ``P_i`` (camera-to-world).
        relative: SE3 ``(B, N-1)`` edges ``T_{i,i+1} = P_i^-1 P_{i+1}``.
        alpha: weight of every edge term relative to the prior terms (paper eq. (4)), ``>= 0``.
        model: ``"paper"`` (eq. (4), smoothed L1 on ``[t, log q]``) or ``"se3"`` (GTSAM).
        prior_weights: ``(w_t, w_r) > 0`` for the prior terms: one pair, or a tensor
            broadcastable to ``(B, N, 2)`` (a pair per window and frame).
        edge_weights: ``(w_t, w_r) >= 0`` for the edge terms (then multiplied by ``alpha``):
            one pair, or a tensor broadcastable to ``(B, N-1, 2)``.
        smoothing: Charbonnier scale ``c`` of the ``"paper"`` model, in the residual's units.
        robust: ``None`` (default), ``"huber"`` or ``"cauchy"``: a robust kernel on every
            prior term (:mod:`.robust`; for ``"se3"`` exactly GTSAM's ``noiseModel.Robust``).
        robust_scale: the kernel's scale ``k`` (required with ``robust``), in the units of
            the prior's weighted distance (docs/posegraph.md, "Weights and robust priors").

    Device and dtype follow ``prior``; ``relative`` must match them.

    Examples:
        >>> import pypose as pp
        >>> import torch
        >>> from geoloc.geometry import PoseGraph, consecutive_relative_poses, pose_errors
        >>> from geoloc.geometry.lie import retract, se3_exp
        >>> g = torch.Generator().manual_seed(0)
        >>> steps = 0.3 * torch.randn(2, 7, 6, generator=g, dtype=torch.float64)
        >>> truth = pp.SE3(se3_exp(steps.cumsum(dim=1)))  # 2 windows of 7 poses
        >>> noise = 0.05 * torch.randn(2, 7, 6, generator=g, dtype=torch.float64)
        >>> prior = pp.SE3(retract(truth.tensor(), noise))  # noisy global poses
        >>> relative = consecutive_relative_poses(truth)  # exact VO edges
        >>> graph = PoseGraph(prior, relative, alpha=4.0, model="se3")
        >>> poses, result = graph.optimize()
        >>> poses.lshape, result.status, result.backend  # CPU, no gradient: the compiled kernel
        (torch.Size([2, 7]), ['converged', 'converged'], 'fused')
        >>> before, after = pose_errors(prior, truth)[0], pose_errors(poses, truth)[0]
        >>> round(float(before.mean()), 3), round(float(after.mean()), 3)  # metres
        (0.091, 0.042)
    """

    def __init__(
        self,
        prior: pp.LieTensor,
        relative: pp.LieTensor,
        *,
        alpha: float = 1.0,
        model: str = "paper",
        prior_weights: WeightsArg = (1.0, 1.0),
        edge_weights: WeightsArg = (1.0, 1.0),
        smoothing: float = DEFAULT_SMOOTHING,
        robust: str | None = None,
        robust_scale: float | None = None,
    ) -> None:
        if model not in MODELS:
            raise ValueError(f"model: expected one of {MODELS}, got {model!r}")
        P = _poses(prior, "prior", None)
        B, N = P.shape[:2]
        if N < 2:
            raise ValueError(f"prior: a pose graph needs at least 2 poses per window, got N={N}")
        T = _poses(relative, "relative", (B, N - 1))
        if T.dtype != P.dtype or T.device != P.device:
            raise ValueError(
                f"relative: dtype/device {T.dtype}/{T.device} differ from prior's {P.dtype}/{P.device}"
            )
        self.alpha = _number(alpha, "alpha", ">= 0")
        self.smoothing = _number(smoothing, "smoothing", "> 0")
        self.robust = check_robust(robust, robust_scale)
        weights = [
            _factor_weights(prior_weights, "prior_weights", (B, N, 2), True, P),
            self.alpha * _factor_weights(edge_weights, "edge_weights", (B, N - 1, 2), False, P),
        ]
        self.model = model
        self.num_windows, self.num_nodes = B, N
        self._prior = P
        self._Z_batch = torch.cat([P, T], dim=1)  # (B, F, 7): priors, then edges
        Bw = max(w.shape[0] for w in weights)  # 1 when every weight is a pair
        pairs = torch.cat([w.expand(Bw, -1, 2) for w in weights], dim=1)  # (Bw, F, 2)
        self._w_batch = pairs.repeat_interleave(3, dim=-1)  # (Bw, F, 6)
        self._w = self._w_batch.permute(2, 1, 0)  # (6, F, Bw), the torch backend's layout
        inputs = dict(prior=P, relative=T, prior_weights=prior_weights, edge_weights=edge_weights)
        self._grad_inputs = [k for k, t in inputs.items() if torch.is_tensor(t) and t.requires_grad]

    # The torch backend's layouts, built on its first use (the fused backend needs none).
    @functools.cached_property
    def _Z(self) -> torch.Tensor:
        return _components_first(self._Z_batch)

    @functools.cached_property
    def _Z_inv(self) -> torch.Tensor:
        return se3_inverse(self._Z, 0)

    def _evaluate(
        self, X: torch.Tensor, model: str, robust: tuple[str, float] | None
    ) -> Evaluation:
        """The objective at ``X`` ``(7, N, B)`` of this graph's factors under ``model``."""
        Z_inv = self._Z_inv if model == "se3" else None
        return evaluate(model, X, self._Z, self._w, self.smoothing, Z_inv, robust)

    def cost(self, poses: pp.LieTensor) -> torch.Tensor:
        """The objective ``(B,)`` at ``poses`` SE3 ``(B, N)`` (``"se3"``: GTSAM's ``graph.error``)."""
        X = _components_first(_poses(poses, "poses", (self.num_windows, self.num_nodes)))
        return self._evaluate(X, self.model, self.robust).cost

    def optimize(
        self,
        initial: pp.LieTensor | None = None,
        *,
        max_iterations: int = 200,
        tol: float | None = None,
        step_tol: float | None = None,
        step_dtype: torch.dtype | None = None,
        warn: bool = True,
        backend: str = "auto",
    ) -> tuple[pp.LieTensor, PoseGraphResult]:
        """Levenberg-Marquardt from ``initial`` (default: the priors).

        Args:
            initial: SE3 ``(B, N)`` starting poses.
            max_iterations: at most this many LM iterations per window (>= 1).
            tol: converged when an accepted step lowers the cost by at most ``tol`` times the
                cost; default ``1e-12`` in float64, ``1e-6`` in float32.
            step_tol: also require the last step's largest tangent component to be at most
                this (default: none); e.g. ``1e-12`` for poses exact to near machine precision.
            step_dtype: dtype of each step's Jacobians and linear solve (default: the
                problem's); ``torch.float32`` runs the torch backend faster to the same optimum
                (docs/posegraph.md, "Structure"), not for differentiating.
            warn: emit a :class:`ConvergenceWarning` when some window did not converge.
            backend: ``"torch"``, ``"fused"`` or ``"auto"`` (default: ``"fused"`` when it
                applies, see :meth:`fused_unavailable`; else a ``ValueError`` says why).

        Returns:
            The optimized poses SE3 ``(B, N)`` and a :class:`PoseGraphResult`. Gradients flow
            to ``prior``, ``relative`` and tensor weights through the unrolled iterations.
        """
        if backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        if type(max_iterations) is not int or max_iterations < 1:
            raise ValueError(f"max_iterations: expected an int >= 1, got {max_iterations!r}")
        if tol is None:
            tol = 1e-12 if self._prior.dtype == torch.float64 else 1e-6
        tol = _number(tol, "tol", ">= 0")
        shape = (self.num_windows, self.num_nodes)
        X0 = _components_first(
            self._prior if initial is None else _poses(initial, "initial", shape)
        )
        step_tol = float("inf") if step_tol is None else float(step_tol)
        if not step_tol >= 0:
            raise ValueError(f"step_tol: must be >= 0, got {step_tol}")
        if step_dtype not in (None, torch.float32, torch.float64):
            raise ValueError(
                f"step_dtype: expected torch.float32, torch.float64 or None, got {step_dtype!r}"
            )
        why_not = self.fused_unavailable(initial, step_dtype)
        if backend == "fused" and why_not is not None:
            raise ValueError(f"backend: 'fused' does not apply here: {why_not}")
        if initial is None and self.robust is not None and self.model == "paper":
            # From the priors every L1 prior term sits at its kink, which holds a wrong prior
            # in place whenever it outweighs its edges there: start from least squares.
            with torch.no_grad():
                fused = backend != "torch" and self.fused_unavailable(None, step_dtype) is None
                X0 = self._solve(
                    "se3", None, X0, max_iterations, tol, math.inf, step_dtype, fused
                ).poses.contiguous()
        fused = backend != "torch" and why_not is None
        s = self._solve(
            self.model, self.robust, X0, max_iterations, tol, step_tol, step_dtype, fused
        )
        names = [STATUS_NAMES[int(c)] for c in s.status.tolist()]
        converged = s.status == CONVERGED
        result = PoseGraphResult(
            s.iterations, s.cost, converged, names, s.cost_history, "fused" if fused else "torch"
        )
        if warn and not result.all_converged:
            bad = torch.nonzero(~result.converged).squeeze(1).tolist()
            reasons = sorted({result.status[k] for k in bad})
            warnings.warn(
                f"PoseGraph.optimize: {len(bad)} of {self.num_windows} windows did not converge "
                f"({'; '.join(reasons)}), e.g. window {bad[0]}",
                ConvergenceWarning,
                stacklevel=2,
            )
        return pp.SE3(s.poses.permute(2, 1, 0)), result

    def fused_unavailable(
        self, initial: pp.LieTensor | None = None, step_dtype: torch.dtype | None = None
    ) -> str | None:
        """Why the ``"fused"`` backend cannot run this graph, or ``None`` if it can: it needs
        CPU tensors, no gradient (grad mode off, or no input requires grad), float64 steps."""
        if self._prior.device.type != "cpu":
            return f"the inputs are on {self._prior.device}; the fused kernel runs on CPU"
        if step_dtype == torch.float32:
            return "step_dtype=torch.float32 asks for float32 steps; the fused kernel takes float64"
        if torch.is_grad_enabled():
            needs = list(self._grad_inputs)
            if initial is not None and initial.requires_grad:
                needs.append("initial")
            if needs:
                return (
                    f"a gradient is needed ({', '.join(needs)} requires grad); the fused "
                    "kernel is not differentiable (use torch.no_grad() or detached inputs)"
                )
        return None

    def _solve(
        self,
        model: str,
        robust: tuple[str, float] | None,
        X0: torch.Tensor,
        max_iterations: int,
        tol: float,
        step_tol: float,
        step_dtype: torch.dtype | None,
        use_fused: bool,
    ) -> LMState:
        """LM on this graph's factors with ``model`` and ``robust``, from ``X0`` ``(7, N, B)``."""
        if use_fused:
            from geoloc.geometry.posegraph import fused  # numba: loaded on first use

            return fused.optimize_chains(
                model,
                self._Z_batch,
                self._w_batch,
                self.smoothing,
                robust,
                X0.permute(2, 1, 0),
                max_iterations,
                tol,
                step_tol,
                torch.get_num_threads(),
            )
        steps = X0.dtype if step_dtype is None else step_dtype
        return levenberg_marquardt(
            lambda X: self._evaluate(X, model, robust),
            lambda ev: linearize_at(ev, self._Z, self.smoothing, steps),
            X0,
            max_iterations,
            tol,
            step_tol,
        )
