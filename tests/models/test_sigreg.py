"""SIGReg: Gaussian vs collapsed inputs, shared directions, and exactness under DDP (gloo)."""

from __future__ import annotations

import os

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from jepax.models.sigreg import SIGReg


def test_gaussian_scores_low_and_collapse_scores_high():
    g = torch.Generator().manual_seed(0)
    reg = SIGReg(knots=17, num_proj=256)
    gauss = float(reg(torch.randn(2, 512, 32, generator=g)))
    collapsed = float(reg(torch.full((2, 512, 32), 0.3) + 1e-3 * torch.randn(2, 512, 32)))
    low_rank = float(reg(torch.randn(2, 512, 2, generator=g) @ torch.randn(2, 32, generator=g)))
    wide = float(reg(3.0 * torch.randn(2, 512, 32, generator=g)))
    assert gauss < 2.0
    assert collapsed > 50 * gauss and low_rank > 5 * gauss and wide > 50 * gauss


def test_directions_depend_on_call_counter_only():
    a, b = SIGReg(num_proj=8, seed=3), SIGReg(num_proj=8, seed=3)
    z = torch.randn(1, 16, 4)
    assert float(a(z)) == float(b(z))  # same counter -> same directions -> same value
    assert int(a.calls) == 1
    torch.testing.assert_close(a.directions(4, 1), b.directions(4, 1))
    assert not torch.allclose(a.directions(4, 0), a.directions(4, 1))
    torch.testing.assert_close(a.directions(4, 5).norm(dim=0), torch.ones(8))


def _worker(rank: int, world: int, init_file: str, z: torch.Tensor, out: dict) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        reg = SIGReg(num_proj=64, seed=1)
        local = z[:, rank::world].clone().requires_grad_(True)  # interleaved shards
        value = reg(local)
        value.backward()
        out[rank] = (float(value), local.grad.clone())
    finally:
        dist.destroy_process_group()


def test_two_gloo_ranks_equal_one_process_on_the_concatenated_batch(tmp_path):
    torch.manual_seed(0)
    world = 2
    z = torch.randn(3, 64, 8) * 1.5 + 0.2
    full = z.clone().requires_grad_(True)
    ref_t = SIGReg(num_proj=64, seed=1)(full)
    ref_t.backward()
    ref = ref_t.item()
    init_file = str(tmp_path / "pg")
    with mp.Manager() as manager:
        out = manager.dict()
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        mp.spawn(_worker, args=(world, init_file, z, out), nprocs=world, join=True)
        out = dict(out)
    for rank in range(world):
        value, grad = out[rank]
        assert abs(value - ref) < 1e-5 * max(1.0, abs(ref))
        # Each rank gets world x its samples' gradient; DDP's averaging divides it back out.
        torch.testing.assert_close(grad / world, full.grad[:, rank::world], rtol=1e-4, atol=1e-7)


def _reference_sigreg(reg: SIGReg, z: torch.Tensor, call: int) -> torch.Tensor:
    """SIGReg written as plain autograd (LeWM's formula), for the fused kernel to match."""
    x = z @ reg.directions(z.shape[-1], call).to(z.dtype)
    xt = x.unsqueeze(-1) * reg.t.to(z.dtype)
    n = z.shape[1]
    err = (xt.cos().mean(1) - reg.phi.to(z.dtype)).square() + xt.sin().mean(1).square()
    return ((err @ reg.weights.to(z.dtype)) * n).mean()


def test_fused_characteristic_function_matches_autograd_value_and_gradient():
    g = torch.Generator().manual_seed(0)
    # Latents of a half-trained model: correlated, off-centre, one wide direction.
    z = torch.randn(3, 96, 16, generator=g) @ torch.randn(16, 16, generator=g) + 0.5
    z[..., 0] *= 4.0
    reg = SIGReg(num_proj=64, seed=2)
    mine = z.clone().requires_grad_(True)
    ref = z.clone().requires_grad_(True)
    value = reg(mine)
    expected = _reference_sigreg(reg, ref, call=0)
    value.backward()
    expected.backward()
    torch.testing.assert_close(value, expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(mine.grad, ref.grad, rtol=1e-4, atol=1e-6)
    assert mine.grad.abs().max() > 0


def test_fused_characteristic_function_gradcheck():
    from jepax.models.sigreg import _ECFSums

    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, 5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    t = torch.linspace(0.0, 3.0, 7, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: _ECFSums.apply(x, t), (x,))
