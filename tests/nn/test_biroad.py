"""Tests of the BiRoAD module and the param-matched PairedMLP ablation."""

from __future__ import annotations

import os
import socket

import hypothesis.strategies as st
import pytest
import torch
from hypothesis import given, settings

from biroad.nn import BRANCH_KEYS, BiRoAD, PairedMLP, activation_ratios, swap_arms


def _randomise(module: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Give every parameter a non-trivial value (biases included), so no property holds by luck."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.5)
    return module


def _reference(m: BiRoAD, x: torch.Tensor) -> torch.Tensor:
    """The paper's equations written out literally, from the module's own weights."""
    f_l, f_r = x[..., 0, :], x[..., 1, :]
    mean, diff = (f_l + f_r) / 2, (f_l - f_r) / 2

    def mlp(layer1: torch.nn.Linear, layer2: torch.nn.Linear, v: torch.Tensor) -> torch.Tensor:
        return layer2(torch.relu(layer1(v)))

    z_s = mlp(m.phi_s.fc1, m.phi_s.fc2, mean)
    z_a = (mlp(m.phi_a.fc1, m.phi_a.fc2, diff) - mlp(m.phi_a.fc1, m.phi_a.fc2, -diff)) / 2
    ws = z_s @ m.w_s.weight.T + m.w_s.bias
    wa = z_a @ m.w_a.weight.T + (m.w_a.bias if m.w_a.bias is not None else 0)
    delta = torch.stack([ws + wa, ws - wa], dim=-2)
    return x + delta if m.mode == "residual" else delta


leading_shapes = st.lists(st.integers(1, 4), min_size=0, max_size=3)


@settings(max_examples=30, deadline=None)
@given(
    lead=leading_shapes,
    dim=st.integers(1, 24),
    hidden=st.one_of(st.none(), st.integers(1, 24)),
    mode=st.sampled_from(["residual", "direct"]),
    fused=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_matches_the_paper_equations_and_is_exchange_equivariant(lead, dim, hidden, mode, fused, seed):
    m = _randomise(BiRoAD(dim, hidden_dim=hidden, mode=mode, fused=fused), seed)
    x = torch.randn((*lead, 2, dim), generator=torch.Generator().manual_seed(seed + 1))
    out = m(x)
    assert out.shape == x.shape
    torch.testing.assert_close(out, _reference(m, x), rtol=1e-5, atol=1e-5)
    # Exchange equivariance: BiRoAD(swap(x)) == swap(BiRoAD(x)). The construction makes this exact
    # in floating point (every term is either shared or negated), so no tolerance is needed.
    assert torch.equal(m(swap_arms(x)), swap_arms(out))


def test_branch_symmetries_under_swap():
    m = _randomise(BiRoAD(16, hidden_dim=24))
    x = torch.randn(5, 7, 2, 16)
    _, br = m(x, return_branches=True)
    _, br_sw = m(swap_arms(x), return_branches=True)
    assert set(BRANCH_KEYS) <= set(br)
    for key in ("sym_update", "z_sym", "mean"):  # swap-invariant
        assert torch.equal(br_sw[key], br[key]), key
    for key in ("anti_update", "z_anti", "diff"):  # flips sign
        assert torch.equal(br_sw[key], -br[key]), key
    # the branches are not trivially zero
    assert br["anti_update"].abs().mean() > 1e-3 and br["sym_update"].abs().mean() > 1e-3


def test_branches_recompose_the_output():
    m = _randomise(BiRoAD(12))
    x = torch.randn(3, 2, 12)
    out, br = m(x, return_branches=True)
    torch.testing.assert_close(out[..., 0, :], x[..., 0, :] + br["sym_update"] + br["anti_update"])
    torch.testing.assert_close(out[..., 1, :], x[..., 1, :] + br["sym_update"] - br["anti_update"])
    torch.testing.assert_close(br["mean"] + br["diff"], x[..., 0, :])
    torch.testing.assert_close(br["mean"] - br["diff"], x[..., 1, :])


def test_direct_is_residual_minus_input():
    res = _randomise(BiRoAD(10, mode="residual"))
    direct = BiRoAD(10, mode="direct")
    direct.load_state_dict(res.state_dict())
    x = torch.randn(4, 3, 2, 10)
    torch.testing.assert_close(direct(x), res(x) - x)
    assert not torch.allclose(direct(x), res(x))


def test_fused_odd_branch_equals_two_calls():
    # in float64 the two forms agree to rounding error; in float32 to ~1e-6 relative
    m = _randomise(BiRoAD(32, hidden_dim=48)).double()
    x = torch.randn(64, 2, 32, dtype=torch.float64)
    m.fused = True
    out_fused, br_fused = m(x, return_branches=True)
    m.fused = False
    out_two, br_two = m(x, return_branches=True)
    torch.testing.assert_close(br_fused["z_anti"], br_two["z_anti"], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out_fused, out_two, rtol=1e-12, atol=1e-12)
    d = br_two["diff"]
    two_calls = 0.5 * (m.phi_a(d) - m.phi_a(-d))
    torch.testing.assert_close(m.phi_a.odd_part(d), two_calls, rtol=1e-12, atol=1e-12)
    m32 = m.float()
    x32 = x.float()
    m32.fused = True
    fused32 = m32(x32)
    m32.fused = False
    torch.testing.assert_close(fused32, m32(x32), rtol=1e-4, atol=1e-4)  # float32 rounding


def test_layer_structure():
    m = BiRoAD(8, hidden_dim=5)
    assert m.w_a.bias is None, "W_A must have no bias by default (exact antisymmetry)"
    assert m.w_s.bias is not None
    assert m.phi_s.fc1.out_features == 5 and m.phi_a.fc1.out_features == 5
    assert BiRoAD(8).phi_s.fc1.out_features == 8  # hidden defaults to dim


def test_release_bias_variant_adds_a_fixed_offset_and_breaks_equivariance():
    m = _randomise(BiRoAD(6, antisym_bias=True, mode="direct"))
    assert m.w_a.bias is not None
    zero = torch.zeros(1, 2, 6)
    out = m(zero)
    sym = m.w_s(m.phi_s(zero[:, 0]))
    torch.testing.assert_close(out[:, 0], sym + m.w_a.bias)  # +b on the left
    torch.testing.assert_close(out[:, 1], sym - m.w_a.bias)  # -b on the right
    x = torch.randn(8, 2, 6)
    assert not torch.allclose(m(swap_arms(x)), swap_arms(m(x)), atol=1e-4)


@pytest.mark.parametrize("mode", ["residual", "direct"])
@pytest.mark.parametrize("antisym_bias", [False, True])
def test_gradients_reach_every_parameter(mode, antisym_bias):
    m = _randomise(BiRoAD(16, mode=mode, antisym_bias=antisym_bias))
    x = torch.randn(8, 3, 2, 16, requires_grad=True)
    (m(x) ** 2).sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None, f"{name} received no gradient"
        assert p.grad.abs().sum() > 0, f"{name} received a zero gradient"
    assert x.grad is not None and x.grad.abs().sum() > 0


@pytest.mark.parametrize(
    ("shape", "match"),
    [
        ((16,), "at least 2 dims"),
        ((4, 3, 16), "arm axis"),
        ((4, 1, 16), "arm axis"),
        ((4, 2, 15), "feature size 16"),
    ],
)
@pytest.mark.parametrize("cls", [BiRoAD, PairedMLP])
def test_wrong_shapes_are_refused(cls, shape, match):
    m = cls(16)
    with pytest.raises(ValueError, match=match) as err:
        m(torch.randn(shape))
    assert str(tuple(shape)) in str(err.value)  # says what came


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="mode"):
        BiRoAD(8, mode="additive")
    with pytest.raises(ValueError, match="dim"):
        BiRoAD(0)
    with pytest.raises(ValueError, match="hidden_dim"):
        BiRoAD(8, hidden_dim=0)
    with pytest.raises(ValueError, match="mode"):
        PairedMLP(8, mode="residuals")


@pytest.mark.parametrize("dim", [16, 32, 64, 120, 256])
@pytest.mark.parametrize("hidden", [None, 64])
def test_paired_mlp_matches_parameter_count(dim, hidden):
    n_biroad = sum(p.numel() for p in BiRoAD(dim, hidden_dim=hidden).parameters())
    n_mlp = sum(p.numel() for p in PairedMLP(dim, hidden_dim=hidden).parameters())
    assert abs(n_mlp - n_biroad) / n_biroad <= 0.02, (n_mlp, n_biroad)


def test_paired_mlp_is_not_equivariant_in_general():
    m = _randomise(PairedMLP(16))
    x = torch.randn(32, 2, 16)
    assert m(x).shape == x.shape
    assert not torch.allclose(m(swap_arms(x)), swap_arms(m(x)), atol=1e-3)
    direct = PairedMLP(16, mode="direct")
    direct.load_state_dict(m.state_dict())
    torch.testing.assert_close(direct(x), m(x) - x)


def test_activation_ratios():
    m = _randomise(BiRoAD(16))
    x = torch.randn(10, 2, 16)
    with torch.no_grad():
        _, br = m(x, return_branches=True)
    ratios = activation_ratios(x, br)
    ref = x.norm(dim=-1).mean()
    assert ratios["alpha_s"] == pytest.approx(float(br["sym_update"].norm(dim=-1).mean() / ref))
    assert ratios["alpha_a"] == pytest.approx(float(br["anti_update"].norm(dim=-1).mean() / ref))
    with pytest.raises(ValueError, match="zero"):
        activation_ratios(torch.zeros(3, 2, 16), br)


@pytest.mark.parametrize(("fused", "n_linear"), [(True, 6), (False, 8)])
def test_batched_with_a_fixed_number_of_products(fused, n_linear):
    # No Python loop over the batch: a large input runs the same ops as a tiny one. The fused odd
    # branch needs one product per phi_A layer; the two-call form (the paper's release) needs two.
    m = BiRoAD(8, fused=fused)
    counts = []
    for x in (torch.randn(1, 2, 8), torch.randn(64, 32, 2, 8)):
        with torch.autograd.profiler.profile() as prof:
            m(x)
        counts.append([e.name for e in prof.function_events].count("aten::linear"))
    assert counts == [n_linear, n_linear]


def test_bf16_autocast():
    m = _randomise(BiRoAD(32))
    x = torch.randn(16, 2, 32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out, br = m(x, return_branches=True)
        direct = BiRoAD(32, mode="direct")
        direct.load_state_dict(m.state_dict())
        out_direct = direct(x)
    # the products run in bf16; the residual stream keeps the input's dtype (x + Δf promotes)
    assert br["sym_update"].dtype == br["anti_update"].dtype == torch.bfloat16
    assert out.dtype == x.dtype and out_direct.dtype == torch.bfloat16
    ref = m(x)
    assert (out - ref).abs().max() <= 0.02 * ref.abs().max()  # bf16 keeps ~3 significant digits
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert torch.equal(m(swap_arms(x)), swap_arms(m(x)))


@pytest.mark.slow
def test_torch_compile_fullgraph():
    m = _randomise(BiRoAD(32))
    compiled = torch.compile(m, fullgraph=True)
    x = torch.randn(4, 5, 2, 32, requires_grad=True)
    out = compiled(x)
    torch.testing.assert_close(out, m(x), rtol=1e-5, atol=1e-5)
    out.sum().backward()
    assert all(p.grad is not None for p in m.parameters())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, state: dict, x: torch.Tensor, out: str) -> None:
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel as DDP

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        m = BiRoAD(16)
        m.load_state_dict(state)
        ddp = DDP(m)
        shard = x.chunk(world)[rank]
        # mean over the full batch = mean over shards of per-shard means (equal shard sizes)
        (ddp(shard) ** 2).mean().backward()
        if rank == 0:
            torch.save({n: p.grad.clone() for n, p in m.named_parameters()}, out)
        dist.barrier()  # neither rank tears the group down while the other still uses it
    finally:
        dist.destroy_process_group()


@pytest.mark.slow
def test_ddp_two_processes_gives_the_single_process_gradient(tmp_path):
    import torch.multiprocessing as mp

    ref = _randomise(BiRoAD(16))
    x = torch.randn(8, 3, 2, 16)
    (ref(x) ** 2).mean().backward()
    state = {k: v.clone() for k, v in ref.state_dict().items()}
    out = str(tmp_path / "grads.pt")
    mp.spawn(_ddp_worker, args=(2, _free_port(), state, x, out), nprocs=2, join=True)
    grads = torch.load(out)
    for name, p in ref.named_parameters():
        torch.testing.assert_close(grads[name], p.grad, rtol=1e-5, atol=1e-6)
