"""The paper's baselines (`--method vae|contrastive|identity`): each writes the paper's encoder
file, which the downstream commands take unchanged, and the trained ones learn."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import SHIPPED, run_tdrp

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder import fit
from tdrp_cli.encoder.fit import EpisodeStates, FitConfig, Trainer, fit_encoder, split_episodes
from tdrp_cli.encoder.io import load_encoder
from tdrp_cli.errors import OptionError

SMALL = {"dim": 8, "hidden": (32, 32), "epochs": 4, "seed": 1}


@pytest.fixture(scope="module")
def shipped_train():
    data = load_dataset(SHIPPED).subset(np.arange(30))
    train, _ = split_episodes(data, FitConfig())
    return EpisodeStates.from_dataset(data, train)


@pytest.mark.parametrize("method", ["vae", "contrastive", "identity"])
def test_baseline_file_is_a_drop_in_for_goals_and_shape(tmp_path, tiny_dataset, method):
    enc = tmp_path / f"{method}.pt"
    options = ["--epochs", "2", "--hidden", "32,32", "--dim", "8", "--val-frac", "0.34", "--json"]
    fitted = run_tdrp("fit-encoder", tiny_dataset, "-o", enc, "--method", method, *options)
    assert fitted.code == 0, fitted.stderr
    metrics = fitted.json()
    assert metrics["epochs"] == (0 if method == "identity" else 2)
    assert -1 <= metrics["val_encoder_pairs_spearman"] <= 1
    payload = torch.load(enc, weights_only=True)
    assert payload["format"] == "tdrp.encoder" and payload["method"] == method
    model, _ = load_encoder(enc)
    data = load_dataset(tiny_dataset)
    z = model.encode(data.obs)
    assert z.shape == (data.num_steps, data.obs.shape[1] if method == "identity" else 8) and np.isfinite(z).all()
    if method == "identity":  # the normalised observations, and the file says nothing was trained
        expected = (data.obs - model.obs_mean.numpy()) / model.obs_std.numpy()
        assert np.allclose(z, expected, atol=1e-5) and payload["train"]["epochs"] == 0
        assert "train_loss" not in metrics
    goals, reward = tmp_path / "goals.pt", tmp_path / "reward.pt"
    made = run_tdrp("goals", enc, tiny_dataset, "-o", goals, "--clusters", "3")
    assert made.code == 0, made.stderr
    shaped = run_tdrp("shape", enc, goals, "-o", reward, "--preset", "maze")
    assert shaped.code == 0, shaped.stderr


def test_vae_reconstruction_falls_and_the_encoder_outputs_the_mean(shipped_train):
    trainer = Trainer(FitConfig(method="vae", **{**SMALL, "epochs": 20}), shipped_train, None)
    objective = trainer.objective
    before = objective.parts(trainer.encoder, shipped_train.states)
    history = trainer.run()
    after = objective.parts(trainer.encoder, shipped_train.states)
    assert after["reconstruction"] < 0.7 * before["reconstruction"], (before, after)
    assert history[-1].train_loss < history[0].train_loss
    obs = torch.from_numpy(shipped_train.states[:50])
    with torch.no_grad():
        hidden = trainer.encoder.net[:-1](trainer.encoder.normalise(obs))
        assert torch.equal(trainer.encoder(obs), trainer.encoder.net[-1](hidden))
    in_adam = {id(p) for group in trainer.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in objective.parameters()} <= in_adam  # the decoder and log-variance head learn


def test_contrastive_loss_falls_and_w_is_trained(shipped_train):
    trainer = Trainer(FitConfig(method="contrastive", **{**SMALL, "epochs": 40}), shipped_train, None)
    history = trainer.run()
    losses = [r.train_loss for r in history]
    assert losses[-1] < 0.6 * losses[0], losses  # the first epoch starts near chance, log(batch)
    assert not torch.equal(trainer.objective.W.detach(), torch.eye(8))


@pytest.mark.parametrize("method", ["vae", "contrastive"])
def test_same_seed_same_weights(method):
    data = load_dataset(SHIPPED).subset(np.arange(30))
    config = FitConfig(method=method, dim=8, hidden=(32, 32), epochs=2, seed=2)
    first, second = fit_encoder(data, config), fit_encoder(data, config)
    for key, value in first.encoder.state_dict().items():
        assert torch.equal(value, second.encoder.state_dict()[key]), key
    other = fit_encoder(data, FitConfig(method=method, dim=8, hidden=(32, 32), epochs=2, seed=3))
    assert not torch.equal(other.encoder.net[0].weight, first.encoder.net[0].weight)


@pytest.mark.parametrize("method", ["vae", "contrastive"])
def test_torchrun_is_refused_for_objectives_with_their_own_weights(monkeypatch, shipped_train, method):
    monkeypatch.setattr(fit, "rank_and_world", lambda: (0, 2))
    with pytest.raises(OptionError, match="one process"):
        Trainer(FitConfig(method=method, **SMALL), shipped_train, None)
