import math

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geoloc.geometry import PoseDistance, heteroscedastic_distance, logq_to_pose, pose_to_logq
from tests.geometry.strategies import poses


def _scipy_distance(a: pp.LieTensor, b: pp.LieTensor, beta: float, gamma: float) -> float:
    """Eq. (7) from scipy's rotation vectors: log q on the w >= 0 hemisphere is half of it."""
    xa, xb = a.tensor().numpy(), b.tensor().numpy()
    wa = Rotation.from_quat(xa[3:]).as_rotvec() / 2
    wb = Rotation.from_quat(xb[3:]).as_rotvec() / 2
    dt = np.abs(xa[:3] - xb[:3]).sum()
    return float(dt * math.exp(-beta) + beta + np.abs(wa - wb).sum() * math.exp(-gamma) + gamma)


@given(poses(), poses(), st.floats(-3, 3), st.floats(-3, 3))
def test_distance_matches_scipy_rotation_vectors(a, b, beta, gamma):
    # at exactly w = 0 the two hemispheres meet and either log q is right
    assume(abs(float(a.tensor()[6])) > 1e-9 and abs(float(b.tensor()[6])) > 1e-9)
    D = PoseDistance(beta=beta, gamma=gamma).double()
    # the weights are stored in float32 until .double(); compare at the stored values
    expected = _scipy_distance(a, b, D.beta.item(), D.gamma.item())
    assert D(a, b).item() == pytest.approx(expected, rel=1e-9, abs=1e-9)


@given(poses(), poses())
def test_distance_ignores_the_quaternion_sign(a, b):
    assume(abs(float(b.tensor()[6])) > 1e-9)
    flipped = pp.SE3(torch.cat([b.tensor()[:3], -b.tensor()[3:]]))
    D = PoseDistance(beta=-3.0, gamma=0.5).double()
    assert D(a, flipped).item() == pytest.approx(D(a, b).item(), rel=1e-12, abs=1e-12)


def test_distance_value_by_hand():
    D = PoseDistance(beta=1.0, gamma=-2.0, reduction="none").double()
    v_hat = torch.tensor([[1.0, 2.0, 3.0, 0.1, 0.0, 0.0]], dtype=torch.float64)
    v = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.2, 0.0]], dtype=torch.float64)
    expected = 6.0 * math.exp(-1.0) + 1.0 + 0.3 * math.exp(2.0) - 2.0
    assert D(logq_to_pose(v_hat), logq_to_pose(v))[0].item() == pytest.approx(expected, rel=1e-12)
    assert D.logq_distance(v_hat, v)[0].item() == pytest.approx(expected, rel=1e-12)


def test_reductions_agree():
    a, b = pp.randn_SE3(4, 3, dtype=torch.float64), pp.randn_SE3(4, 3, dtype=torch.float64)
    none = PoseDistance(reduction="none")(a, b).detach()
    assert none.shape == (4, 3)
    with torch.no_grad():
        assert float(PoseDistance(reduction="mean")(a, b)) == pytest.approx(float(none.mean()))
        assert float(PoseDistance(reduction="sum")(a, b)) == pytest.approx(float(none.sum()))


def test_weights_learn_and_fixed_weights_do_not():
    a, b = pp.randn_SE3(8, dtype=torch.float64), pp.randn_SE3(8, dtype=torch.float64)
    D = PoseDistance()
    assert {n for n, _ in D.named_parameters()} == {"beta", "gamma"}
    D(a, b).backward()
    assert D.beta.grad is not None and D.gamma.grad is not None
    fixed = PoseDistance(learnable=False)
    assert list(fixed.parameters()) == []
    assert {n for n, _ in fixed.named_buffers()} == {"beta", "gamma"}


def test_gradients_reach_the_prediction():
    v = torch.tensor([[0.1, 0.2, 0.3, 0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    target = logq_to_pose(torch.tensor([[0.0, 0.0, 0.0, 0.3, 0.1, -0.2]], dtype=torch.float64))
    PoseDistance()(logq_to_pose(v), target).backward()
    assert torch.isfinite(v.grad).all() and float(v.grad.abs().sum()) > 0


def test_paper_default_initialization():
    D = PoseDistance()
    assert D.beta.item() == -3.0 and D.gamma.item() == 0.0


def test_bad_arguments():
    with pytest.raises(ValueError, match="reduction"):
        PoseDistance(reduction="max")
    with pytest.raises(ValueError, match="same batch shape"):
        PoseDistance()(pp.randn_SE3(2), pp.randn_SE3(3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        PoseDistance().logq_distance(torch.zeros(2, 7), torch.zeros(2, 7))


def test_logq_matches_pose_path():
    a = pp.randn_SE3(5, dtype=torch.float64)
    b = pp.randn_SE3(5, dtype=torch.float64)
    D = PoseDistance(reduction="none")
    torch.testing.assert_close(D(a, b), D.logq_distance(pose_to_logq(a), pose_to_logq(b)))


@given(st.floats(-3, 3), st.floats(-3, 3))
def test_per_sample_distance_with_one_pair_is_eq7(beta: float, gamma: float) -> None:
    g = torch.Generator().manual_seed(0)
    v_hat = torch.randn(4, 5, 6, generator=g, dtype=torch.float64)
    v = torch.randn(4, 5, 6, generator=g, dtype=torch.float64)
    D = PoseDistance(beta=beta, gamma=gamma, reduction="none").double()
    scales = torch.stack([D.beta, D.gamma]).detach().expand(4, 5, 2)
    torch.testing.assert_close(
        heteroscedastic_distance(v_hat, v, scales), D.logq_distance(v_hat, v)
    )


def test_per_sample_distance_is_minimal_at_the_log_residual() -> None:
    """r e^-s + s is least at s = log r: e^s learns the expected L1 residual of each sample."""
    v = torch.zeros(3, 6, dtype=torch.float64)
    v_hat = torch.tensor(
        [[0.3, 0, 0, 0.02, 0, 0], [0, 0.1, 0, 0, 0.01, 0.01], [1, 1, 0, 0, 0, 0.5]]
    )
    s = torch.zeros(3, 2, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([s], max_iter=200, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = heteroscedastic_distance(v_hat.double(), v, s).sum()
        loss.backward()
        return loss

    opt.step(closure)
    r = torch.stack([v_hat[:, :3].abs().sum(-1), v_hat[:, 3:].abs().sum(-1)], -1).double()
    torch.testing.assert_close(s.detach(), r.log(), atol=1e-4, rtol=0)


def test_per_sample_distance_checks_shapes() -> None:
    with pytest.raises(ValueError, match="log_scale"):
        heteroscedastic_distance(torch.zeros(2, 6), torch.zeros(2, 6), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="log_scale"):
        heteroscedastic_distance(torch.zeros(2, 6), torch.zeros(2, 6), torch.zeros(3, 2))
