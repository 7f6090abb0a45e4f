"""`jepax train-action-prior` end to end, and the planner configs as Hydra composes them."""

from __future__ import annotations

import json

import pytest
import torch
from hydra import compose, initialize_config_module
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from plan_toys import ToyWorldModel

from jepax.cli import main
from jepax.plan.action_vae import load_action_prior
from jepax.plan.config import PlannerConfig, register_configs
from jepax.plan.factory import build_planner
from jepax.plan.zcem import ZCEMPlanner


def test_train_action_prior_end_to_end(smoke_corpus, tmp_path):
    out = tmp_path / "prior"
    main(
        [
            "train-action-prior",
            f"data={smoke_corpus}",
            f"out={out}",
            "preset=smoke",
            "prior.steps=20",
        ]
    )
    d = out / "action_prior"
    assert {p.name for p in d.iterdir()} == {
        "weights.pt",
        "config.json",
        "metrics.jsonl",
        "action_prior.json",
    }
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["train"]["steps"] == 20 and cfg["preset"] == "smoke"
    assert cfg["model"] == {"latent_dim": 32, "hidden": 512, "macro_steps": 5, "chunk_dim": 25}
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == 20 and all(r["loss"] == r["loss"] for r in rows)  # finite
    result = json.loads((d / "action_prior.json").read_text())
    assert result["train"]["chunks"] > 0 and "protocol" in result
    vae = load_action_prior(out)
    assert vae.decode(torch.zeros(1, 32)).shape == (1, 5, 25)

    # The saved prior drives z-CEM through the factory (planner.prior=<dir>).
    node = compose_planner(
        ["+planner=zcem", "+search=smoke", f"planner.prior={out}"], as_dataclass=False
    )
    planner = build_planner(node, ToyWorldModel(5, 25))  # a DictConfig is accepted
    assert isinstance(planner, ZCEMPlanner)
    z = torch.zeros(1, 1, 125)
    r = planner.plan(z, torch.ones(1, 125), encoded=True)
    assert r.actions.shape == (1, 5, 25) and r.best_costs.shape == (2, 1)


def compose_planner(overrides, as_dataclass=True):
    """The ``planner`` node of a composition of the packaged YAML (schema-checked)."""
    register_configs()
    with initialize_config_module("jepax.conf", version_base=None):
        node = compose(overrides=overrides).planner
    if not as_dataclass:
        return node
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(PlannerConfig), node))


def test_planner_yaml_defaults_are_the_paper_settings():
    for name in ("cem", "zcem", "random"):
        cfg = compose_planner([f"+planner={name}", "+search=paper"])
        assert cfg.name == name and cfg.horizon == 5 and cfg.action_block == 5
        assert cfg.receding_horizon == 5
        s = cfg.search
        assert (s.samples, s.iterations, s.elites, s.init_std) == (300, 30, 30, 1.0)
    smoke = compose_planner(["+planner=cem", "+search=smoke"]).search
    assert (smoke.samples, smoke.iterations) == (16, 2)


def test_unknown_planner_keys_fail_at_composition():
    with pytest.raises(ConfigCompositionException):
        compose_planner(["+planner=cem", "+search=smoke", "planner.search.sample=3"])
