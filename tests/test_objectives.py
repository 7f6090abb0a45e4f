"""The objective: per-arm term sets, Equation 3, wiring of each arm, weights and NaN handling."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import default_collate

from jepax.models.world_model import VisualWorldModel, apply_dynamics
from jepax.objectives import (
    ARMS,
    LossConfig,
    NonFiniteLossError,
    TrainingSystem,
    combine,
    compute_terms,
    count_parameters,
    loss_weights,
)
from jepax.testing import SyntheticWindows
from jepax.train import compose_config

EXPECTED_TERMS = {
    "visual": {"pred_o2o", "sigreg_o"},
    "jepax": {"pred_o2o", "pred_o2s", "pred_s2o", "pred_s2s", "sigreg_o", "sigreg_s"},
    "cross_only": {"pred_o2o", "pred_o2s", "pred_s2o", "pred_s2s", "sigreg_o", "sigreg_s"},
    "share_only": {"pred_o2o", "pred_s2s", "sigreg_o", "sigreg_s"},
    "align_only": {"pred_o2o", "pred_s2s", "align", "sigreg_o", "sigreg_s"},
    "distill": {"pred_o2o", "pred_s2s", "distill", "sigreg_o", "sigreg_s"},
    "regress": {"pred_o2o", "sigreg_o", "regress"},
    "shuffle": {"pred_o2o", "pred_o2s", "pred_s2o", "pred_s2s", "sigreg_o", "sigreg_s"},
    "fut_abs": {"pred_o2o", "sigreg_o", "fut_abs"},
    "fut_delta": {"pred_o2o", "sigreg_o", "fut_delta"},
}
"""The arms of the paper (Appendix H-I), written out independently of jepax.objectives.ARMS."""


@pytest.fixture(scope="module")
def cfg():
    return compose_config("smoke")


@pytest.fixture
def batch():
    ds = SyntheticWindows(num_windows=6, image_size=32, history=3, seed=0)
    return default_collate([ds[i] for i in range(len(ds))])


def _system(cfg, arm, seed=0):
    torch.manual_seed(seed)
    return TrainingSystem(cfg.model, LossConfig(sigreg_num_proj=32), arm)


def test_arm_table_lists_exactly_the_paper_arms():
    assert set(ARMS) == set(EXPECTED_TERMS)


@pytest.mark.parametrize("arm", sorted(EXPECTED_TERMS))
def test_each_arm_computes_exactly_its_terms(cfg, batch, arm):
    system = _system(cfg, arm)
    terms = compute_terms(system, batch)
    assert set(terms) == EXPECTED_TERMS[arm]
    weights = loss_weights(arm, LossConfig())
    assert set(weights) == set(terms)
    loss = combine(terms, weights)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()


def test_weights_are_the_papers(cfg):
    w = loss_weights("jepax", LossConfig())
    assert w == {
        "pred_o2o": 1.0,
        "pred_o2s": 1.0,
        "pred_s2o": 1.0,
        "pred_s2s": 1.0,
        "sigreg_o": 0.09,
        "sigreg_s": 0.09,
    }
    assert loss_weights("align_only", LossConfig())["align"] == 1.0
    assert loss_weights("regress", LossConfig())["regress"] == 1.0


def test_shuffle_is_the_jepax_objective_with_data_side_pairing():
    assert ARMS["shuffle"].terms == ARMS["jepax"].terms
    assert ARMS["shuffle"].predictors == ARMS["jepax"].predictors == "shared"
    assert ARMS["shuffle"].partner and not any(a.partner for n, a in ARMS.items() if n != "shuffle")


def test_parallelogram_identity_of_equation_3(cfg, batch):
    terms, lat = compute_terms(_system(cfg, "jepax"), batch, return_latents=True)
    four = sum(terms[k] for k in ("pred_o2o", "pred_o2s", "pred_s2o", "pred_s2s"))
    zo, zs = lat["z_o"][:, 1:], lat["z_s"][:, 1:]
    mu = 0.5 * (zo + zs)
    rhs = (
        2 * (lat["p_o"] - mu).square().mean()
        + 2 * (lat["p_s"] - mu).square().mean()
        + (zo - zs).square().mean()
    )
    torch.testing.assert_close(four, rhs, rtol=1e-5, atol=1e-6)


def test_shared_and_separate_predictors_are_wired_as_named(cfg, batch):
    shared = _system(cfg, "jepax")
    assert shared.phys_predictor is None
    _, lat = compute_terms(shared, batch, return_latents=True)
    act = shared.wm.embed_actions(batch["action"])
    p_s = apply_dynamics(shared.wm.predictor, shared.wm.pred_proj, lat["z_s"][:, :3], act)
    torch.testing.assert_close(lat["p_s"], p_s)
    for arm in ("cross_only", "distill"):
        sep = _system(cfg, arm)
        assert sep.phys_predictor is not None and sep.phys_pred_proj is not None
        terms = compute_terms(sep, batch)
        grads = torch.autograd.grad(
            terms["pred_s2s"], list(sep.wm.predictor.parameters()), allow_unused=True
        )
        assert all(g is None or torch.count_nonzero(g) == 0 for g in grads)


def test_distill_couples_only_towards_a_frozen_physical_latent(cfg, batch):
    system = _system(cfg, "distill")
    terms = compute_terms(system, batch)
    phys = list(system.physical.parameters())
    grads = torch.autograd.grad(terms["distill"], phys, allow_unused=True, retain_graph=True)
    assert all(g is None for g in grads)
    enc = torch.autograd.grad(terms["distill"], list(system.wm.projector.parameters()))
    assert any(torch.count_nonzero(g) for g in enc)


def test_align_reaches_both_encoders(cfg, batch):
    system = _system(cfg, "align_only")
    terms = compute_terms(system, batch)
    g_phys = torch.autograd.grad(
        terms["align"], list(system.physical.head.parameters()), retain_graph=True
    )
    g_vis = torch.autograd.grad(terms["align"], list(system.wm.projector.parameters()))
    assert any(torch.count_nonzero(g) for g in g_phys) and any(
        torch.count_nonzero(g) for g in g_vis
    )


def test_regress_and_fut_ignore_masked_pose_dimensions(cfg, batch):
    for arm in ("regress", "fut_abs", "fut_delta"):
        system = _system(cfg, arm).eval()
        ref = compute_terms(system, batch)
        noisy = dict(batch)
        noisy["pose_target"] = batch["pose_target"].masked_fill(~batch["pose_mask"][:, None], 1e3)
        out = compute_terms(system, noisy)
        torch.testing.assert_close(out[arm], ref[arm])


def test_fut_delta_targets_the_increment(cfg, batch):
    system = _system(cfg, "fut_delta").eval()
    shifted = dict(batch)
    shifted["pose_target"] = batch["pose_target"] + 5.0  # a constant offset cancels in s' - s
    torch.testing.assert_close(
        compute_terms(system, shifted)["fut_delta"], compute_terms(system, batch)["fut_delta"]
    )


def test_deployed_model_has_the_visual_parameter_count_in_every_arm(cfg):
    n_visual = count_parameters(VisualWorldModel(cfg.model))
    keys = set(VisualWorldModel(cfg.model).state_dict())
    for arm in ARMS:
        deployed = _system(cfg, arm).deployed()
        assert count_parameters(deployed) == n_visual, arm
        assert set(deployed.state_dict()) == keys, arm


def test_non_finite_loss_names_the_term(cfg, batch):
    bad = dict(batch)
    bad["obj_tokens"] = batch["obj_tokens"].clone()
    bad["obj_tokens"][:, :, 0] = float("nan")  # slot 0 is occupied: the physical branch breaks
    terms = compute_terms(_system(cfg, "jepax"), bad)
    with pytest.raises(NonFiniteLossError, match="pred_s2s") as err:
        combine(terms, loss_weights("jepax", LossConfig()), where="step=7")
    assert "pred_o2o" not in str(err.value) and "step=7" in str(err.value)


def test_mismatched_weight_keys_raise(cfg, batch):
    terms = compute_terms(_system(cfg, "visual"), batch)
    with pytest.raises(KeyError, match="sigreg_o"):
        combine(terms, {"pred_o2o": 1.0})


def test_bad_batch_names_the_field(cfg, batch):
    bad = dict(batch)
    bad["ee_token"] = batch["ee_token"][..., :12]
    with pytest.raises(ValueError, match="ee_token"):
        compute_terms(_system(cfg, "jepax"), bad)
