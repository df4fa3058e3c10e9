import pytest
import torch
import torch.nn.functional as F

from geoloc.models import ConvLSTM


def reference(cell: ConvLSTM, x: torch.Tensor):
    """Textbook ConvLSTM: one convolution over [x_t, h_{t-1}], state starting at zero."""
    B, T, _, h, w = x.shape
    C = cell.hidden_channels
    weight = torch.cat([cell.input_conv.weight, cell.hidden_conv.weight], dim=1)
    hs = torch.zeros(B, C, h, w)
    cs = torch.zeros(B, C, h, w)
    outs, cells = [], []
    for t in range(T):
        g = F.conv2d(torch.cat([x[:, t], hs], 1), weight, cell.input_conv.bias, padding=1)
        i, f, o, u = g.chunk(4, 1)
        cs = torch.sigmoid(f) * cs + torch.sigmoid(i) * torch.tanh(u)
        hs = torch.sigmoid(o) * torch.tanh(cs)
        outs.append(hs)
        cells.append(cs)
    return torch.stack(outs, 1), torch.stack(cells, 1)


def test_matches_textbook_convlstm():
    torch.manual_seed(0)
    cell = ConvLSTM(5, 4, 3)
    torch.nn.init.normal_(cell.input_conv.bias)
    x = torch.randn(2, 4, 5, 3, 6)
    out, c = cell(x)
    want_out, want_c = reference(cell, x)
    torch.testing.assert_close(out, want_out)
    torch.testing.assert_close(c, want_c)


def test_parameters_equal_one_convolution_over_the_concatenation():
    cell = ConvLSTM(512, 512, 3)
    assert sum(p.numel() for p in cell.parameters()) == (1024 * 9 + 1) * 2048


def test_bad_input():
    with pytest.raises(ValueError, match="kernel_size"):
        ConvLSTM(2, 2, 4)
    with pytest.raises(ValueError, match=r"\(B, T, C, h, w\)"):
        ConvLSTM(2, 2)(torch.zeros(1, 2, 3, 3))


def test_step_by_step_is_the_whole_clip():
    torch.manual_seed(0)
    cell = ConvLSTM(5, 4, 3)
    x = torch.randn(2, 4, 5, 3, 6)
    out, c = cell(x)
    state = None
    for t in range(4):
        state = cell.step(cell.input_gates(x[:, t]), state)
        assert torch.equal(state[0], out[:, t]) and torch.equal(state[1], c[:, t])


def test_a_wide_convlstm_computes_the_same_gate_by_gate():
    torch.manual_seed(0)
    cell = ConvLSTM(8, 512, 3)  # wide enough for the CPU's gate-by-gate convolutions
    x = torch.randn(2, 3, 8, 2, 3)
    want_out, want_c = reference(cell, x)
    out, c = cell(x)
    torch.testing.assert_close(out, want_out, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(c, want_c, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(cell.input_gates(x[:, 0]), cell.input_conv(x[:, 0]))
