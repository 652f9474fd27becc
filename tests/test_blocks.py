"""The fused SiLU(LayerNorm(x)) block computes what the two modules compute, and keeps less for backward."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from csdream_cli.kernels.norm_silu import _LayerNormSiLU, norm_silu
from csdream_cli.world_models.blocks import DenseNormAct, LayerNorm


def _norm(size: int, dtype: torch.dtype = torch.float32) -> LayerNorm:
    norm = LayerNorm(size).to(dtype)
    with torch.no_grad():  # away from the (1, 0) initialisation, so gamma and beta matter
        norm.weight.uniform_(0.5, 1.5)
        norm.bias.uniform_(-0.5, 0.5)
    return norm


def _channels_last_view(n: int, c: int, hw: int) -> torch.Tensor:
    """An NHWC view of a channels-last NCHW tensor, as the conv stacks hand it to the norm."""
    return torch.randn(n, c, hw, hw).to(memory_format=torch.channels_last).permute(0, 2, 3, 1)


def _run(fn, x: torch.Tensor, norm: LayerNorm, grad: torch.Tensor) -> list[torch.Tensor | None]:
    x = x.detach().requires_grad_(x.requires_grad)
    for p in norm.parameters():
        p.grad = None
    out = fn(norm, x)
    out.backward(grad)
    return [out.detach(), x.grad, norm.weight.grad, norm.bias.grad]


@pytest.mark.parametrize("make_input", [
    lambda: _channels_last_view(8, 32, 16),  # a conv stage
    lambda: torch.randn(4, 16, 64),  # an MLP over [T, B, F]
])
def test_the_fused_block_matches_layernorm_then_silu_in_values_and_gradients(make_input):
    torch.manual_seed(0)
    x = make_input().requires_grad_()
    norm = _norm(x.shape[-1])
    grad = torch.randn(x.shape)
    fused = _run(norm_silu, x, norm, grad)
    unfused = _run(lambda n, v: F.silu(n(v)), x, norm, grad)
    for a, b in zip(fused, unfused):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_frozen_parameters_or_an_input_without_gradient_get_none():
    torch.manual_seed(0)
    norm, x, grad = _norm(32), torch.randn(64, 32), torch.randn(64, 32)
    norm.requires_grad_(False)
    x.requires_grad_()
    out = norm_silu(norm, x)
    out.backward(grad)
    ref = x.detach().requires_grad_()
    F.silu(norm(ref)).backward(grad)
    torch.testing.assert_close(x.grad, ref.grad, rtol=1e-5, atol=1e-5)
    assert norm.weight.grad is None and norm.bias.grad is None
    norm.requires_grad_(True)
    x = torch.randn(64, 32)
    norm_silu(norm, x).backward(grad)  # only gamma and beta need gradients
    w_grad = norm.weight.grad.clone()
    norm.weight.grad = None
    F.silu(norm(x)).backward(grad)
    torch.testing.assert_close(w_grad, norm.weight.grad, rtol=1e-5, atol=1e-5)


def test_the_fused_backward_passes_gradcheck_in_float64():
    torch.manual_seed(0)
    norm = _norm(6, torch.float64)
    x = torch.randn(5, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v, w, b: _LayerNormSiLU.apply(v, w, b, norm.eps), (x, norm.weight, norm.bias))


@pytest.mark.cpu_isa  # bf16 kernels: rerun with oneDNN and ATen held to AVX2 (test_hardware.py)
def test_under_autocast_the_dense_block_is_the_plain_modules():
    torch.manual_seed(0)
    block = DenseNormAct(16, 32)
    x = torch.randn(4, 16, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = block(x)
        ref = F.silu(block.norm(block.linear(x)))
    assert out.dtype == ref.dtype == torch.bfloat16
    assert type(out.grad_fn).__name__ != "_LayerNormSiLUBackward"
    torch.testing.assert_close(out, ref)


def _gru_cell(input_size: int, deter: int):
    """A GRU cell whose LayerNorm has non-trivial gain and bias (seeded)."""
    from csdream_cli.world_models.blocks import LayerNormGRUCell

    torch.manual_seed(0)
    cell = LayerNormGRUCell(input_size, deter)
    with torch.no_grad():
        cell.norm.weight.uniform_(0.5, 1.5)
        cell.norm.bias.uniform_(-0.5, 0.5)
    return cell


@pytest.mark.cpu_isa  # bf16 kernels: rerun with oneDNN and ATen held to AVX2 (test_hardware.py)
def test_under_cpu_autocast_the_fused_gru_runs_the_plain_kernels_and_keeps_less():
    """bf16 Linear output, mixed-dtype LayerNorm, float32 gates and state: the same values and
    gradients as the modules, while keeping only the bf16 Linear output and the state."""
    from csdream_cli.kernels.gru_gates import _LayerNormGRUGates
    from csdream_cli.kernels.gru_gates import gru_gates as _gru_gates

    cell = _gru_cell(32, 8)
    x, deter = torch.randn(4, 32, requires_grad=True), torch.randn(4, 8, requires_grad=True)
    grad = torch.randn(4, 8)
    results = []
    for fused in (True, False):
        x.grad = deter.grad = None
        cell.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            if fused:
                h = cell(x.to(torch.bfloat16), deter)
                assert type(h.grad_fn).__name__ == "_LayerNormGRUGatesBackward"
            else:
                inputs = torch.cat([deter.to(torch.bfloat16), x.to(torch.bfloat16)], -1)
                h = _gru_gates(cell.norm(cell.linear(inputs)).float(), deter)
        assert h.dtype == torch.float32
        h.backward(grad)
        results.append([h.detach(), x.grad, deter.grad, *(p.grad for p in cell.parameters())])
    for a, b in zip(*results):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    pre = torch.randn(256, 24, dtype=torch.bfloat16, requires_grad=True)
    h = torch.randn(256, 8, requires_grad=True)
    kept = _saved_bytes(lambda: _LayerNormGRUGates.apply(pre * 1.0, cell.norm.weight, cell.norm.bias, 1e-3, h * 1.0))
    kept_unfused = _saved_bytes(lambda: _gru_gates(cell.norm(pre * 1.0).float(), h * 1.0))
    assert 2 * kept < kept_unfused


def _saved_bytes(fn) -> int:
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        if not isinstance(t, torch.nn.Parameter):
            seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        fn()
    return sum(seen.values())


def test_a_block_keeps_one_activation_for_backward_where_the_modules_keep_two():
    torch.manual_seed(0)
    norm = _norm(64)
    x = torch.randn(256, 64, requires_grad=True)
    activation = x.numel() * x.element_size()
    fused = _saved_bytes(lambda: norm_silu(norm, x * 1.0))
    unfused = _saved_bytes(lambda: F.silu(norm(x * 1.0)))
    # fused: x (+ per-row mean and 1/std); unfused: x, the normalised values (+ statistics)
    assert activation <= fused < 1.1 * activation
    assert unfused >= 2 * activation


def _reference_encoder_forward(encoder, image: torch.Tensor) -> torch.Tensor:
    """The v1 encoder with the plain modules (every intermediate kept by autograd)."""
    x = (image.float() / 255.0 - 0.5).permute(0, 3, 1, 2)
    for conv, norm in zip(encoder.convs, encoder.norms):
        x = F.silu(norm(conv(x).permute(0, 2, 3, 1))).permute(0, 3, 1, 2)
    return x.permute(0, 2, 3, 1).reshape(x.shape[0], -1)


def test_a_conv_stack_keeps_one_activation_per_stage_and_gets_the_same_gradients():
    import weakref

    from csdream_cli.world_models.blocks import ConvEncoder

    torch.manual_seed(0)
    encoder = ConvEncoder((32, 32, 3), depth=4).to(memory_format=torch.channels_last)
    image = torch.randint(0, 256, (6, 32, 32, 3), dtype=torch.uint8)
    conv_inputs: list[weakref.ref] = []
    hooks = [conv.register_forward_pre_hook(lambda _m, args: conv_inputs.append(weakref.ref(args[0])))
             for conv in encoder.convs[1:]]
    out = encoder(image)
    for hook in hooks:
        hook.remove()
    # the graph is alive (out), yet no block output that feeds a conv is kept: it is recomputed
    assert len(conv_inputs) == len(encoder.convs) - 1 and all(ref() is None for ref in conv_inputs)
    grad = torch.randn(out.shape)
    out.backward(grad)
    fused = {name: p.grad.clone() for name, p in encoder.named_parameters()}
    encoder.zero_grad()
    ref_out = _reference_encoder_forward(encoder, image)
    ref_out.backward(grad)
    torch.testing.assert_close(out, ref_out, rtol=1e-5, atol=1e-5)
    for name, p in encoder.named_parameters():
        torch.testing.assert_close(fused[name], p.grad, rtol=1e-4, atol=1e-5, msg=name)


def test_the_fused_gru_cell_matches_the_v1_gates_and_keeps_only_the_linear_output():
    from csdream_cli.kernels.gru_gates import _LayerNormGRUGates
    from csdream_cli.kernels.gru_gates import gru_gates as _gru_gates

    cell = _gru_cell(12, 16)
    x, deter = torch.randn(32, 12, requires_grad=True), torch.randn(32, 16, requires_grad=True)
    grad = torch.randn(32, 16)
    out = cell(x, deter)
    assert type(out.grad_fn).__name__ == "_LayerNormGRUGatesBackward"
    out.backward(grad)
    fused = [out.detach(), x.grad, deter.grad, *(p.grad for p in cell.parameters())]
    x.grad = deter.grad = None
    cell.zero_grad()
    ref = _gru_gates(cell.norm(cell.linear(torch.cat([deter, x], -1))), deter)
    ref.backward(grad)
    for a, b in zip(fused, [ref.detach(), x.grad, deter.grad, *(p.grad for p in cell.parameters())]):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    pre = torch.randn(256, 48, requires_grad=True)
    h = torch.randn(256, 16, requires_grad=True)
    kept = _saved_bytes(lambda: _LayerNormGRUGates.apply(pre * 1.0, cell.norm.weight, cell.norm.bias, 1e-3, h * 1.0))
    kept_unfused = _saved_bytes(lambda: _gru_gates(cell.norm(pre * 1.0), h * 1.0))
    state = h.numel() * 4
    assert kept < 4.5 * state < 2 * 4.5 * state < kept_unfused  # pre (3 states) + h (+ statistics)
    # gradcheck of the hand-written chain rule
    pre64 = torch.randn(4, 9, dtype=torch.float64, requires_grad=True)
    h64 = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
    w64 = torch.rand(9, dtype=torch.float64, requires_grad=True)
    b64 = torch.randn(9, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, w, b, d: _LayerNormGRUGates.apply(p, w, b, 1e-3, d), (pre64, w64, b64, h64))
