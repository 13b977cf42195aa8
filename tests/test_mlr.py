"""`--method mlr`, masked latent reconstruction over windows of states: it writes the paper's
encoder file, which the downstream commands take unchanged, it learns, it is reproducible, and
episodes shorter than the window give shorter windows instead of an error; the logged actions,
where the data has them, are tokens between the states, never masked."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from conftest import SHIPPED, run_tdrp

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder.episodes import Windows
from tdrp_cli.encoder.fit import EpisodeStates, FitConfig, Trainer, fit_encoder, split_episodes
from tdrp_cli.encoder.io import load_encoder
from tdrp_cli.encoder.objectives import mlr

SMALL = {"method": "mlr", "dim": 8, "hidden": (32, 32)}


@pytest.fixture(scope="module")
def tiny_train(tiny_dataset) -> EpisodeStates:
    data = load_dataset(tiny_dataset)
    train, _ = split_episodes(data, FitConfig(val_frac=0.0))
    return EpisodeStates.from_dataset(data, train)


def test_fit_writes_a_drop_in_encoder_file(tmp_path, tiny_dataset):
    enc = tmp_path / "mlr.pt"
    options = ["--epochs", "2", "--hidden", "32,32", "--dim", "8", "--val-frac", "0.34", "--json"]
    fitted = run_tdrp("fit-encoder", tiny_dataset, "-o", enc, "--method", "mlr", *options)
    assert fitted.code == 0, fitted.stderr
    metrics = fitted.json()
    assert metrics["epochs"] == 2 and 0 < metrics["val_loss"] < 2  # 1 - cos
    assert -1 <= metrics["val_encoder_pairs_spearman"] <= 1
    payload = torch.load(enc, weights_only=True)
    assert payload["format"] == "tdrp.encoder" and payload["method"] == "mlr"
    assert payload["train"]["batch"] == 128 and payload["config"]["hidden"] == [32, 32]
    assert all(key.startswith(("net.", "obs_")) for key in payload["state_dict"])  # phi alone, no heads
    model, _ = load_encoder(enc)
    data = load_dataset(tiny_dataset)
    z = model.encode(data.obs)
    assert z.shape == (data.num_steps, 8) and np.isfinite(z).all()
    report = run_tdrp("eval-encoder", enc, tiny_dataset, "--env", "maze:umaze", "--json")
    assert report.code == 0, report.stderr
    figures = report.json()
    for key in ("pairs_spearman", "truth_spearman_goal", "descent"):
        assert -1 <= figures[f"encoder_{key}"] <= 1, key
    goals, reward = tmp_path / "goals.pt", tmp_path / "reward.pt"
    made = run_tdrp("goals", enc, tiny_dataset, "-o", goals, "--clusters", "3")
    assert made.code == 0, made.stderr
    shaped = run_tdrp("shape", enc, goals, "-o", reward, "--preset", "maze")
    assert shaped.code == 0, shaped.stderr


def test_same_seed_same_weights_and_max_updates_bounds_the_fit():
    data = load_dataset(SHIPPED).subset(np.arange(30))
    config = FitConfig(**SMALL, epochs=3, max_updates=6, seed=2)
    first, second = fit_encoder(data, config), fit_encoder(data, config)
    assert first.updates == 6 and len(first.history) == 1  # the bound stops the first epoch
    for key, value in first.encoder.state_dict().items():
        assert torch.equal(value, second.encoder.state_dict()[key]), key
    assert first.history[-1].val_loss == second.history[-1].val_loss
    other = fit_encoder(data, FitConfig(**SMALL, epochs=3, max_updates=6, seed=3))
    assert not torch.equal(other.encoder.net[0].weight, first.encoder.net[0].weight)


def test_loss_falls_and_the_heads_and_momentum_encoder_learn(tiny_train):
    trainer = Trainer(FitConfig(**SMALL, epochs=6, batch=32, seed=1), tiny_train, None)
    objective = trainer.objective
    heads = [p.detach().clone() for p in objective.parameters()]
    target = objective.target_encoder.net[0].weight.detach().clone()
    history = trainer.run()
    losses = [r.train_loss for r in history]
    assert losses[-1] < 0.5 * losses[0], losses
    in_adam = {id(p) for group in trainer.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in objective.parameters()} <= in_adam
    assert all(not torch.equal(a, p) for a, p in zip(heads, objective.parameters(), strict=True))
    moved = objective.target_encoder.net[0].weight
    assert not torch.equal(moved, target) and not torch.equal(moved, trainer.encoder.net[0].weight)  # an EMA
    assert not any(p.requires_grad for p in objective.target_encoder.parameters())


def test_the_padding_of_a_short_window_is_neither_read_nor_masked():
    rng = np.random.default_rng(0)
    sizes = np.array([3, 16, 20], np.int64)
    states = rng.standard_normal((int(sizes.sum()), 4)).astype(np.float32)
    starts = np.array([0, 3, 19], np.int64)
    data = EpisodeStates(states, starts, sizes, np.arange(3), np.ones(3, bool))
    rows, valid = Windows(data, 16).rows(torch.arange(7))
    assert valid[0].sum() == 3 and valid[1:].all()
    encoder = Trainer(FitConfig(**SMALL, epochs=1, batch=7), data, None).encoder
    objective = mlr.MlrObjective(encoder, 7, data)
    elsewhere = torch.where(valid, rows, 30)  # what the padding holds must not matter
    with torch.no_grad():
        loss = objective.loss_sum(encoder, objective.states, rows, valid, np.random.default_rng(1))
        other = objective.loss_sum(encoder, objective.states, elsewhere, valid, np.random.default_rng(1))
    assert torch.isfinite(loss) and torch.allclose(loss, other, atol=1e-6)
    mask = objective._mask(valid, np.random.default_rng(2), 4)
    assert not mask[~valid].any() and (mask.sum(dim=(1, 2)) == 2 * valid.sum(dim=1)).all()  # half the entries


def test_a_dataset_of_episodes_shorter_than_the_window_fits(tmp_path):
    data, enc = tmp_path / "short.mcap", tmp_path / "short.pt"
    collected = run_tdrp(
        "collect", "maze:umaze?start=random", "--policy", "expert", "--episodes", "4", "--max-steps", "6", "-o", data
    )
    assert collected.code == 0, collected.stderr
    fitted = run_tdrp(
        "fit-encoder", data, "-o", enc, "--method", "mlr", "--epochs", "2", "--dim", "8", "--val-frac", "0.5", "--json"
    )
    assert fitted.code == 0, fitted.stderr
    assert 0 < fitted.json()["val_loss"] < 2 and load_encoder(enc)[1]["method"] == "mlr"


def test_action_tokens_sit_between_the_states_unmasked_and_none_falls_back_to_states():
    rng = np.random.default_rng(0)
    sizes, starts = np.array([3, 16, 20], np.int64), np.array([0, 3, 19], np.int64)
    states = rng.standard_normal((int(sizes.sum()), 4)).astype(np.float32)
    actions = rng.uniform(-1, 1, (len(states), 2)).astype(np.float32)
    actions[starts + sizes - 1] = 0.0  # as from_dataset: the final state took no action
    data = EpisodeStates(states, starts, sizes, np.arange(3), np.ones(3, bool), actions)
    encoder = Trainer(FitConfig(**SMALL, epochs=1, batch=7), data, None).encoder
    objective = mlr.MlrObjective(encoder, 7, data)
    states_only = mlr.MlrObjective(encoder, 7, dataclasses.replace(data, actions=None))
    assert states_only.actions is None and len(objective.parameters()) == len(states_only.parameters()) + 3
    rows, valid = objective.windows.rows(torch.arange(len(objective.windows)))
    widths = []
    objective.transformer.register_forward_pre_hook(lambda _, args: widths.append(args[0].shape[1]))

    def loss(moves):
        with torch.no_grad():
            return objective.loss_sum(encoder, objective.states, rows, valid, np.random.default_rng(1), moves)

    logged, flipped, none = loss(objective.actions), loss(-objective.actions), loss(None)
    assert widths == [16 + 15, 16 + 15, 16]  # K states and the K-1 actions between them; None: states only
    assert not torch.allclose(logged, flipped) and not torch.allclose(logged, none)
    with torch.no_grad():
        phi = encoder(objective.states[rows].reshape(-1, 4)).view(*rows.shape, -1)
        tokens, present = objective.tokens(phi, rows, valid, objective.actions)
        moves = objective.action_embed(objective.actions[rows[:, :-1]]) + objective.action_position
    assert torch.allclose(tokens[:, 1::2], moves)  # the logged actions: never masked
    assert present[0].tolist() == [True] * 5 + [False] * 26  # s_0 a_0 s_1 a_1 s_2: no token for s_2's zero row
    assert np.isin(rows[:, :-1][valid[:, 1:]].numpy(), data.transition_starts()).all()  # only real actions
