"""`--method dreamer`: a DreamerV3-style world model trains phi as its observation encoder; the file
is the paper's encoder file, phi reads one observation, never the states before it, and the
dynamics are conditioned on the logged previous action where the data has actions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from conftest import run_tdrp

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder import fit
from tdrp_cli.encoder.fit import EpisodeStates, FitConfig, Trainer, fit_encoder, split_episodes
from tdrp_cli.encoder.io import load_encoder
from tdrp_cli.encoder.objectives.dreamer import CLASSES, GROUPS, DreamerObjective
from tdrp_cli.errors import OptionError

TINY = {"method": "dreamer", "dim": 8, "hidden": (32, 32), "batch": 4, "seed": 1}


@pytest.fixture(scope="module")
def tiny_train(tiny_dataset):
    data = load_dataset(tiny_dataset)
    train, _ = split_episodes(data, FitConfig(**TINY))
    return EpisodeStates.from_dataset(data, train)


def test_the_file_is_a_drop_in_for_eval_goals_and_shape(tmp_path, tiny_dataset):
    enc = tmp_path / "dreamer.pt"
    options = ["--epochs", "2", "--batch", "4", "--hidden", "32,32", "--dim", "8", "--val-frac", "0.34", "--json"]
    fitted = run_tdrp("fit-encoder", tiny_dataset, "-o", enc, "--method", "dreamer", *options)
    assert fitted.code == 0, fitted.stderr
    metrics = fitted.json()
    assert metrics["epochs"] == 2 and np.isfinite(metrics["val_loss"])
    payload = torch.load(enc, weights_only=True)
    assert payload["format"] == "tdrp.encoder" and payload["method"] == "dreamer"
    model, _ = load_encoder(enc)
    z = model.encode(load_dataset(tiny_dataset).obs)
    assert z.shape[1] == 8 and np.isfinite(z).all()
    evaluated = run_tdrp("eval-encoder", enc, tiny_dataset, "--json")
    assert evaluated.code == 0, evaluated.stderr
    goals, reward = tmp_path / "goals.pt", tmp_path / "reward.pt"
    made = run_tdrp("goals", enc, tiny_dataset, "-o", goals, "--clusters", "3")
    assert made.code == 0, made.stderr
    shaped = run_tdrp("shape", enc, goals, "-o", reward, "--preset", "maze")
    assert shaped.code == 0, shaped.stderr


def test_same_seed_same_weights(tiny_dataset):
    data = load_dataset(tiny_dataset)
    config = FitConfig(**{**TINY, "epochs": 2, "seed": 2})
    first, second = fit_encoder(data, config), fit_encoder(data, config)
    for key, value in first.encoder.state_dict().items():
        assert torch.equal(value, second.encoder.state_dict()[key]), key
    other = fit_encoder(data, FitConfig(**{**TINY, "epochs": 2, "seed": 3}))
    assert not torch.equal(other.encoder.net[0].weight, first.encoder.net[0].weight)


def test_the_world_model_loss_falls_and_the_rssm_trains(tiny_train):
    trainer = Trainer(FitConfig(**TINY, epochs=30), tiny_train, None)  # 2 steps an epoch
    objective = trainer.objective
    before = objective.parts(trainer.encoder, tiny_train)
    initial = [p.detach().clone() for p in objective.parameters()]
    history = trainer.run()
    after = objective.parts(trainer.encoder, tiny_train)
    assert after["loss"] < 0.6 * before["loss"], (before, after)
    assert after["reconstruction"] < 0.5 * before["reconstruction"], (before, after)
    assert history[-1].train_loss < history[0].train_loss
    in_adam = {id(p) for group in trainer.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in objective.parameters()} <= in_adam
    assert all(not torch.equal(a, p) for a, p in zip(initial, objective.parameters(), strict=True))


def test_phi_of_a_state_ignores_what_came_before(tiny_train):
    trainer = Trainer(FitConfig(**TINY, epochs=1), tiny_train, None)
    trainer.run()
    encoder = trainer.encoder.eval()
    episode = torch.from_numpy(tiny_train.episode(0))
    with torch.no_grad():  # close, not bit-equal: a batched matmul may sum in another order
        in_order = encoder(episode)
        reversed_ = encoder(episode.flip(0)).flip(0)
        for t in (0, len(episode) // 2, len(episode) - 1):
            alone = encoder(episode[t : t + 1])
            assert torch.allclose(alone[0], in_order[t], rtol=0, atol=1e-6)
            assert torch.allclose(alone[0], reversed_[t], rtol=0, atol=1e-6)


def test_torchrun_is_refused(monkeypatch, tiny_train):
    monkeypatch.setattr(fit, "rank_and_world", lambda: (0, 2))
    with pytest.raises(OptionError, match="one process"):
        Trainer(FitConfig(**TINY), tiny_train, None)


def test_the_dynamics_see_the_previous_action(tiny_train):
    trainer = Trainer(FitConfig(**TINY, epochs=1), tiny_train, None)
    objective, encoder = trainer.objective, trainer.encoder
    assert objective.dynamics_in[0].in_features == GROUPS * CLASSES + tiny_train.actions.shape[1]
    rows, valid = objective.windows.rows(torch.arange(len(objective.windows)))
    previous = objective.previous_actions(rows, objective.actions)
    assert not previous[:, 0].any() and torch.equal(previous[:, 1:], objective.actions[rows[:, :-1]])  # a_{t-1}
    assert np.isin(rows[:, :-1][valid[:, 1:]].numpy(), tiny_train.transition_starts()).all()  # never s_T's zeros
    rows, valid = rows[:4], valid[:4]

    def loss(actions):
        with torch.no_grad():
            terms = objective.terms(encoder, objective.states, rows, np.random.default_rng(0), actions)
            return (objective.loss(terms) * valid).sum()

    logged = loss(objective.actions)
    assert torch.equal(logged, loss(objective.actions))  # same noise, same loss
    assert not torch.allclose(logged, loss(-objective.actions)) and not torch.allclose(logged, loss(None))
    states_only = DreamerObjective(encoder, 4, dataclasses.replace(tiny_train, actions=None))
    assert states_only.actions is None and states_only.dynamics_in[0].in_features == GROUPS * CLASSES
    with torch.no_grad():
        terms = states_only.terms(encoder, states_only.states, rows, np.random.default_rng(0))
    assert torch.isfinite(states_only.loss(terms)).all()
