"""`--method qrl`: the pushed-up distance is the shortest path the transitions allow, it is a
drop-in for the paper's encoder, and bad input is refused."""

from __future__ import annotations

import numpy as np
import torch
from conftest import SHIPPED, run_tdrp
from scipy.stats import spearmanr

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder.fit import EpisodeStates, FitConfig, Trainer, fit_encoder
from tdrp_cli.encoder.objectives.qrl import QrlObjective

SPEED = 0.01  # per step


def line_world(rng: np.random.Generator, episodes: int = 60) -> EpisodeStates:
    """Episodes on a line that walk from a random point in (0.2, 1] to the goal at 0, at SPEED."""
    states, sizes = [], []
    for _ in range(episodes):
        start = rng.uniform(0.2, 1.0)
        x = np.append(np.arange(start, 0.0, -SPEED), 0.0)
        noise = rng.standard_normal(len(x)) * 0.5  # an irrelevant dimension that changes at random
        states.append(np.stack([x, noise], axis=1).astype(np.float32))
        sizes.append(len(x))
    flat = np.concatenate(states)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    return EpisodeStates(flat, starts, np.array(sizes, np.int64), np.arange(episodes), np.ones(episodes, bool))


def test_the_distance_to_the_goal_counts_the_steps():
    """Pushed up until the transitions bind, d(x, goal) is proportional to the steps x / SPEED,
    whatever the noise dimension says. The constraints keep a slack (a mean squared violation
    of 0.01 units), so the distance runs above steps / step by a near-constant factor."""
    train = line_world(np.random.default_rng(0))
    step = 10
    config = FitConfig(method="qrl", step=step, dim=8, hidden=(64, 64), epochs=150, batch=256, seed=0)
    trainer = Trainer(config, train, None)
    trainer.run()
    probe = np.linspace(0.0, 1.0, 21)
    noise = np.random.default_rng(1).standard_normal(len(probe)) * 0.5
    z = trainer.encoder.encode(np.stack([probe, noise], axis=1).astype(np.float32))
    distance = np.linalg.norm(z - z[0], axis=1)
    expected = probe / SPEED / step
    assert spearmanr(distance, probe).statistic > 0.98
    inside = probe >= 0.3  # the data's episodes start in (0.2, 1]
    ratio = distance[inside] / expected[inside]
    assert 0.9 < np.median(ratio) < 2.0 and ratio.max() / ratio.min() < 1.5, ratio


def test_no_successful_episode_is_refused():
    train = line_world(np.random.default_rng(0), episodes=3)
    failed = EpisodeStates(train.states, train.starts, train.sizes, train.source, np.zeros(3, bool))
    try:
        QrlObjective(5, 16, failed)
    except Exception as exc:  # noqa: BLE001 - the message is what is tested
        assert "needs successful episodes" in str(exc)
    else:
        raise AssertionError("no error")


def test_held_out_episodes_without_success_still_get_a_validation_loss():
    train = line_world(np.random.default_rng(0), episodes=20)
    held = line_world(np.random.default_rng(1), episodes=5)
    failed = EpisodeStates(held.states, held.starts, held.sizes, held.source, np.zeros(5, bool))
    objective = QrlObjective(5, 64, train)
    model = torch.nn.Linear(2, 4)
    loss = objective.validation(model, failed)
    assert np.isfinite(loss) and loss != objective.validation(model, held)


def test_same_seed_same_weights():
    data = load_dataset(SHIPPED).subset(np.arange(30))
    config = FitConfig(method="qrl", step=10, dim=8, hidden=(32, 32), epochs=3, seed=2)
    first, second = fit_encoder(data, config), fit_encoder(data, config)
    for key, value in first.encoder.state_dict().items():
        assert torch.equal(value, second.encoder.state_dict()[key]), key


def test_qrl_encoder_is_a_drop_in_for_goals_shape_and_eval(tmp_path, tiny_dataset):
    enc = tmp_path / "qrl.pt"
    fit = run_tdrp("fit-encoder", tiny_dataset, "-o", enc, "--method", "qrl", "--step", "10", "--epochs", "5", "--json")
    assert fit.code == 0, fit.stderr
    assert torch.load(enc, weights_only=True)["method"] == "qrl"
    goals, reward = tmp_path / "goals.pt", tmp_path / "reward.pt"
    assert run_tdrp("goals", enc, tiny_dataset, "-o", goals, "--clusters", "3").code == 0
    shaped = run_tdrp("shape", enc, goals, "-o", reward, "--preset", "maze")
    assert shaped.code == 0, shaped.stderr
    explain = run_tdrp("shape", "--explain", reward, tiny_dataset)
    assert explain.code == 0 and explain.stdout.strip(), explain.stderr
    table = run_tdrp("eval-encoder", enc, tiny_dataset, "--env", "maze:umaze")
    assert table.code == 0 and "qrl" in table.stdout.splitlines()[1]


def test_qrl_on_data_without_success_names_the_file(tmp_path):
    data = tmp_path / "random.mcap"
    made = run_tdrp(
        "collect", "maze:medium?max_steps=5", "--policy", "random", "--episodes", "3", "--seed", "1", "-o", data
    )
    assert made.code == 0, made.stderr
    result = run_tdrp("fit-encoder", data, "-o", tmp_path / "e.pt", "--method", "qrl")
    line = result.error_line()
    assert result.code == 2 and str(data) in line and "successful episodes" in line
    assert not (tmp_path / "e.pt").exists()
