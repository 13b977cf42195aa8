"""goals and shape: the goal set, the reward model file and its inference, as real commands."""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import ENV, run_tdrp, tdrp_command
from stable_baselines3.common.vec_env import DummyVecEnv

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.envs import make_env
from tdrp_cli.errors import OptionError
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.reward.support import QUERY_BLOCK, NearestLogged, normaliser, on_data_slope
from tdrp_cli.reward.wrapper import ShapedReward


def test_goals_from_initial_and_more_clusters_than_states(shaping_models, tiny_dataset, tmp_path):
    result = run_tdrp(
        "goals",
        shaping_models / "enc.pt",
        tiny_dataset,
        "-o",
        tmp_path / "g.pt",
        "--from",
        "initial",
        "--clusters",
        "50",
        "--json",
    )
    assert result.code == 0, result.stderr
    assert result.json()["centres"] == 6 and result.json()["mode"] == "chain"  # one per distinct state


def test_goals_need_a_successful_episode(shaping_models, tmp_path):
    failures = tmp_path / "fail.mcap"
    assert run_tdrp("collect", ENV, "--episodes", "2", "--max-steps", "5", "-o", failures).code == 0
    result = run_tdrp("goals", shaping_models / "enc.pt", failures, "-o", tmp_path / "g.pt")
    assert result.code == 2 and "no successful episode" in result.error_line()
    assert not (tmp_path / "g.pt").exists()


def test_reward_model_file_and_maze_preset(shaping_models, tiny_dataset):
    payload = torch.load(shaping_models / "reward.pt", weights_only=True)
    assert payload["format"] == "tdrp.reward" and payload["obs_dim"] == 10 and payload["form"] == "paper"
    assert payload["env_spec"] == "maze:umaze?start=random&distractors=2" and payload["preset"] == "maze"
    goals = torch.load(shaping_models / "goals.pt", weights_only=True)
    assert payload["lambda"] == pytest.approx(0.5 / goals["start_distance"])  # lambda * d(s_0) = 0.5
    model = RewardModel.load(shaping_models / "reward.pt")
    data = load_dataset(tiny_dataset)
    states = data.episode_states(0)
    d = model.distance(states)
    rewards = data.rewards[data.episode_slice(0)].astype(np.float64)
    assert np.allclose(model.shape(rewards, d[:-1], d[1:]), rewards - model.lam * d[1:])


def test_explain_and_potential_form_telescopes(shaping_models, tiny_dataset, tmp_path):
    result = run_tdrp(
        "shape",
        shaping_models / "enc.pt",
        shaping_models / "goals.pt",
        "-o",
        tmp_path / "p.pt",
        "--form",
        "potential",
        "--gamma",
        "1",
        "--lambda",
        "0.3",
    )
    assert result.code == 0, result.stderr
    rows = run_tdrp("shape", "--explain", tmp_path / "p.pt", tiny_dataset, "--json").json()["episodes"]
    assert len(rows) == 5
    for row in rows:  # with gamma 1 the shaping sums to lambda * (d(s_0) - d(s_T))
        expected = row["raw_return"] + 0.3 * (row["start_distance"] - row["final_distance"])
        assert row["shaped_return"] == pytest.approx(expected, rel=1e-5)
    text = run_tdrp("shape", "--explain", shaping_models / "reward.pt", tiny_dataset)
    assert text.code == 0 and "raw return" in text.stdout and len(text.stdout.splitlines()) == 6


@pytest.mark.parametrize(
    "args,problem",
    [
        (["--lambda", "0.1", "--preset", "Door"], "not both"),
        (["--preset", "Nope"], "unknown preset"),
        (["--form", "cubic"], "--form"),
        (["--lambda", "-1"], "--lambda must be >= 0"),
    ],
)
def test_bad_shape_options(shaping_models, tmp_path, args, problem):
    result = run_tdrp("shape", shaping_models / "enc.pt", shaping_models / "goals.pt", "-o", tmp_path / "r.pt", *args)
    assert result.code == 2 and problem in result.error_line()
    assert not (tmp_path / "r.pt").exists()


def test_shape_refuses_goals_of_another_encoder(shaping_models, tiny_dataset, tmp_path):
    assert (
        run_tdrp(
            "fit-encoder",
            tiny_dataset,
            "-o",
            tmp_path / "other.pt",
            "--step",
            "10",
            "--epochs",
            "1",
            "--hidden",
            "32",
            "--dim",
            "8",
            "--seed",
            "9",
        ).code
        == 0
    )
    result = run_tdrp("shape", tmp_path / "other.pt", shaping_models / "goals.pt", "-o", tmp_path / "r.pt")
    assert result.code == 2 and "another encoder" in result.error_line()


def test_support_guards_the_distance_off_the_data(shaping_models, tiny_dataset, tmp_path):
    result = run_tdrp(
        "shape",
        shaping_models / "enc.pt",
        shaping_models / "goals.pt",
        "--support",
        tiny_dataset,
        "-o",
        tmp_path / "r.pt",
        "--json",
    )
    assert result.code == 0, result.stderr
    data = load_dataset(tiny_dataset)
    guarded = RewardModel.load(tmp_path / "r.pt")
    plain = replace(guarded, support=None)
    support = result.json()["support"]
    assert support["states"] == data.num_steps + data.num_episodes  # every state, each episode's last too
    assert support["slope"] == pytest.approx(on_data_slope(plain.distance, plain.encoder, data))
    assert support["slope"] > 0
    states = np.concatenate([data.episode_states(e) for e in range(data.num_episodes)])
    assert np.allclose(guarded.distance(states), plain.distance(states))  # on the data, D = d
    # off the data (the point moved 0.4 across, its velocity reversed): within the tube d itself, beyond
    # twice its radius never below the nearest logged state's distance, and the slope per unit beyond it
    off = states.copy()
    off[:, data.meta.obs_names.index("observation[0]")] += 0.4
    off[:, [data.meta.obs_names.index(f"observation[{i}]") for i in (2, 3)]] *= -1
    normalised = plain.encoder.normalise(torch.as_tensor(states)).numpy()
    assert np.array_equal(normaliser(plain.encoder)(states), normalised)  # the guard's numpy copy of it, exact
    gaps = np.linalg.norm(plain.encoder.normalise(torch.as_tensor(off)).numpy()[:, None] - normalised[None], axis=2)
    nearest, gap = gaps.argmin(axis=1), gaps.min(axis=1)
    logged = plain.distance(states)[nearest]
    supported, d, tube = guarded.distance(off), plain.distance(off), support["tube"]
    assert 0 < tube < np.percentile(gap, 50)
    held = np.clip(gap / tube - 1, 0, 1)
    expected = d + held * np.maximum(logged - d, 0) + support["slope"] * np.maximum(gap - tube, 0)
    assert np.allclose(supported, expected, atol=1e-4)
    far = gap > 2 * tube
    assert far.mean() > 0.5 and np.all(supported[far] >= logged[far] - 1e-6) and np.all(supported >= d - 1e-9)
    assert np.allclose(supported[gap < tube], d[gap < tube])


def test_the_guards_slope_does_not_depend_on_the_thread_count(tiny_dataset, tmp_path):
    # at the default encoder's width an episode's products run on as many BLAS threads as there
    # are, and the slope's differences of nearby distances carry their rounding: a reward model
    # made on one thread and one made on two would differ, and so would every run keyed by it.
    # Each in a process of its own: a forked one keeps the thread pools of the process it came from
    assert run_tdrp("fit-encoder", tiny_dataset, "-o", tmp_path / "enc.pt", "--epochs", "1").code == 0  # default width
    assert run_tdrp("goals", tmp_path / "enc.pt", tiny_dataset, "-o", tmp_path / "goals.pt").code == 0
    slopes = []
    for threads in ("1", "2"):
        command = [*tdrp_command(), "shape", tmp_path / "enc.pt", tmp_path / "goals.pt", "--support", tiny_dataset]
        command += ["-o", tmp_path / f"r{threads}.pt", "--json"]
        env = {**os.environ, "OMP_NUM_THREADS": threads}
        done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=120)
        assert done.returncode == 0, done.stderr
        slopes.append(json.loads(done.stdout)["support"]["slope"])
    assert slopes[0] == slopes[1] > 0


def test_the_guards_nearest_logged_state_is_the_exact_nearest():
    # logged states on random walks; queries on them, near them and far off, more than one block
    rng = np.random.default_rng(0)
    for columns in (2, 14, 64):
        points = np.cumsum(0.05 * rng.standard_normal((20, 150, columns)), axis=1).reshape(-1, columns)
        points = points.astype(np.float32)
        scale = rng.choice([0.0, 0.05, 3.0], (2 * QUERY_BLOCK + 7, 1))
        noise = scale * rng.standard_normal((len(scale), columns))
        queries = (points[rng.integers(0, len(points), len(scale))] + noise).astype(np.float32)
        off, index = NearestLogged(points)(queries)
        gaps = np.linalg.norm(queries[:, None].astype(np.float64) - points[None], axis=2)
        # the pick is the nearest but between points within float32's rounding of the query's distance
        assert np.mean(index == gaps.argmin(axis=1)) > 0.999
        assert np.allclose(gaps[np.arange(len(queries)), index], gaps.min(axis=1), rtol=0, atol=1e-4)
        assert np.allclose(off, gaps[np.arange(len(queries)), index], rtol=0, atol=1e-9)  # its exact distance
        assert np.all(off[scale[:, 0] == 0] < 1e-4)  # a logged state is on the data


def test_support_data_must_be_the_encoders_env(shaping_models, tmp_path):
    for env, problem in (
        ("maze:umaze", "8-d observations, the reward model takes 10"),
        ("maze:medium?distractors=2", "recorded on maze:medium?distractors=2"),
    ):
        other = tmp_path / "other.mcap"
        assert run_tdrp("collect", env, "--episodes", "1", "--max-steps", "5", "-o", other, "--force").code == 0
        out = tmp_path / "r.pt"
        result = run_tdrp(
            "shape", shaping_models / "enc.pt", shaping_models / "goals.pt", "--support", other, "-o", out
        )
        assert (
            result.code == 2 and result.error_line().startswith(f"tdrp: error: {other}: ") and problem in result.stderr
        )
        assert not out.exists()


def test_preset_door_is_the_papers(shaping_models, tmp_path):
    result = run_tdrp(
        "shape",
        shaping_models / "enc.pt",
        shaping_models / "goals.pt",
        "-o",
        tmp_path / "r.pt",
        "--preset",
        "Door",
        "--json",
    )
    assert result.code == 0 and result.json()["lambda"] == 0.05
    # the scale a preset's lambda gives this encoder, to judge it by: lambda * d(s_0) of the goal set's starts
    goals = torch.load(shaping_models / "goals.pt", weights_only=True)
    assert result.json()["start_shaping"] == pytest.approx(0.05 * goals["start_distance"])


def test_wrapper_batches_and_uses_the_terminal_state(shaping_models):
    model = RewardModel.load(shaping_models / "reward.pt")
    venv = DummyVecEnv([lambda: make_env(f"{ENV}&max_steps=7") for _ in range(3)])
    venv.seed(0)
    env = ShapedReward(venv, model)
    obs = env.reset()
    before = model.distance(obs)
    seen_done = False
    for _ in range(8):
        actions = np.stack([venv.action_space.sample() for _ in range(3)])
        new_obs, shaped, dones, infos = env.step(actions)
        reached = np.stack(
            [info["terminal_observation"] if done else o for o, done, info in zip(new_obs, dones, infos, strict=True)]
        )
        after = model.distance(reached)
        assert np.allclose(shaped, [i["raw_reward"] for i in infos] - model.lam * after, atol=1e-5)
        assert np.allclose(shaped, [i["shaped_reward"] for i in infos], atol=1e-5)
        if dones.any():
            seen_done = True
            assert all("tdrp_episode" in infos[i] for i in np.flatnonzero(dones))
        before = np.where(dones, model.distance(new_obs), after)
    assert seen_done and before.shape == (3,)
    with pytest.raises(OptionError, match="10-d observations"):
        ShapedReward(DummyVecEnv([lambda: make_env("maze:umaze")]), model)


def test_an_episode_succeeded_if_any_of_its_steps_did():
    import gymnasium as gym

    class LeavesTheGoal(gym.Env):
        """At the goal on its second step only, and the horizon alone ends it (robosuite's own episodes)."""

        observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

        def reset(self, seed=None, options=None):
            self.t = 0
            return np.zeros(2, np.float32), {}

        def step(self, action):
            self.t += 1
            return np.zeros(2, np.float32), float(self.t == 2), False, self.t == 5, {"success": self.t == 2}

    env = ShapedReward(DummyVecEnv([LeavesTheGoal, LeavesTheGoal]))
    env.reset()
    episodes = []
    for _ in range(10):
        _, _, dones, infos = env.step(np.zeros((2, 1), np.float32))
        episodes += [infos[i]["tdrp_episode"] for i in np.flatnonzero(dones)]
    assert [e["success"] for e in episodes] == [True] * 4 and all(e["length"] == 5 for e in episodes)


@pytest.mark.parametrize(
    ("spec", "form", "warns"),
    [
        ("gym:CartPole-v1", "paper", True),  # the pole falls: the env ends the episode, no success
        ("gym:CartPole-v1", "potential", False),  # its sum over an episode does not pay for ending early
        ("gym:CartPole-v1", "absorbing", False),  # nor does its charge at a failure
        ("gym:CartPole-v1?max_steps=4", "paper", False),  # the time limit ends them first
    ],
)
def test_the_wrapper_says_once_when_episodes_end_at_failures_under_the_papers_form(spec, form, warns):
    import warnings

    from tdrp_cli.encoder.model import Encoder, EncoderConfig
    from tdrp_cli.reward.wrapper import FAILURE_WINDOW, FailureEndsWarning

    torch.manual_seed(0)
    model = RewardModel(Encoder(EncoderConfig(4, dim=3, hidden=(8,))), torch.zeros(1, 3), 0.1, form=form)
    venv = DummyVecEnv([lambda: make_env(spec)] * 2)
    venv.seed(0)
    env = ShapedReward(venv, model)
    env.reset()
    episodes = 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        while episodes < 2 * FAILURE_WINDOW:
            _, _, dones, _ = env.step(np.array([venv.action_space.sample() for _ in range(2)]))
            episodes += int(dones.sum())
    said = [w for w in caught if issubclass(w.category, FailureEndsWarning)]
    assert len(said) == int(warns)
    if warns:
        message = str(said[0].message)
        assert "--form absorbing" in message and "--form potential" in message
        assert f"of {FAILURE_WINDOW} episodes" in message


@pytest.mark.parametrize(
    ("spec", "charged"),
    [
        ("gym:CartPole-v1", True),  # the pole falls: the env ends the episode without a success
        ("gym:CartPole-v1?max_steps=4", False),  # the time limit ends it: the learner bootstraps, nothing to charge
    ],
)
def test_the_absorbing_form_charges_the_step_that_ends_an_episode_at_a_failure(spec, charged):
    from tdrp_cli.encoder.model import Encoder, EncoderConfig

    torch.manual_seed(0)
    model = RewardModel(Encoder(EncoderConfig(4, dim=3, hidden=(8,))), torch.ones(1, 3), 0.1, form="absorbing")
    venv = DummyVecEnv([lambda: make_env(spec)])
    venv.seed(0)
    env = ShapedReward(venv, model)
    env.reset()
    for _ in range(200):
        obs, shaped, dones, infos = env.step(np.array([venv.action_space.sample()]))
        reached = infos[0]["terminal_observation"][None] if dones[0] else obs
        per_step = infos[0]["raw_reward"] - model.lam * model.distance(reached)[0]
        if not dones[0]:
            assert shaped[0] == pytest.approx(per_step, rel=1e-5)
            continue
        end = infos[0]["raw_reward"] - model.lam * model.distance(reached)[0] / (1 - model.gamma)
        assert shaped[0] == pytest.approx(end if charged else per_step, rel=1e-5)
        assert infos[0]["shaped_reward"] == pytest.approx(shaped[0], rel=1e-5)
        break
    assert dones[0]


def test_the_absorbing_form_leaves_episodes_ended_at_a_success_as_the_papers(shaping_models, tiny_dataset, tmp_path):
    """The maze ends an episode at the goal: `--explain` gives the paper's shaped returns, and the
    form refuses the undiscounted gamma its charge would be infinite at."""
    args = ["shape", shaping_models / "enc.pt", shaping_models / "goals.pt", "--lambda", "0.3"]
    for form in ("paper", "absorbing"):
        assert run_tdrp(*args, "-o", tmp_path / f"{form}.pt", "--form", form).code == 0
    rows = {
        form: run_tdrp("shape", "--explain", tmp_path / f"{form}.pt", tiny_dataset, "--json").json()["episodes"]
        for form in ("paper", "absorbing")
    }
    assert any(row["success"] for row in rows["paper"])
    assert [r["shaped_return"] for r in rows["absorbing"]] == pytest.approx([r["shaped_return"] for r in rows["paper"]])
    result = run_tdrp(*args, "-o", tmp_path / "one.pt", "--form", "absorbing", "--gamma", "1")
    assert result.code == 2 and "--gamma must be < 1" in result.error_line()
    assert not (tmp_path / "one.pt").exists()


@pytest.mark.parametrize("activation", ["relu", "silu", "elu", "tanh", "identity"])
def test_numpy_inference_equals_the_torch_encoder(activation):
    from tdrp_cli.encoder.model import Encoder, EncoderConfig

    torch.manual_seed(0)
    kind = "identity" if activation == "identity" else "mlp"
    encoder = Encoder(
        EncoderConfig(6, dim=5, hidden=(16, 8), activation="relu" if kind == "identity" else activation, kind=kind)
    )
    encoder.set_normaliser(np.linspace(-1, 1, 6), np.linspace(0.5, 2, 6))
    centres = torch.randn(4, encoder.config.out_dim)
    model = RewardModel(encoder, centres, 0.1)
    obs = np.random.default_rng(0).standard_normal((50, 6)).astype(np.float32) * 3
    with torch.no_grad():
        expected = torch.cdist(encoder(torch.from_numpy(obs)), centres).min(dim=1).values.numpy()
    assert np.allclose(model.distance(obs), expected, rtol=1e-4, atol=1e-4)
