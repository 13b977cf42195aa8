"""goals, shape, train, evaluate: the shaped-reward half of the pipeline, as real commands."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
import types

import numpy as np
import pytest
import torch
from conftest import ENV, TINY_PPO, run_tdrp, tdrp_command
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.envs import make_env
from tdrp_cli.errors import OptionError
from tdrp_cli.policies import ClippedMeanPolicy
from tdrp_cli.policy_file import load_policy
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.reward.wrapper import ShapedReward
from tdrp_cli.rl.run_dir import RunDir


@pytest.fixture(scope="module")
def models(tmp_path_factory, tiny_dataset):
    """encoder, goals and reward model files made from the tiny dataset by the real commands."""
    out = tmp_path_factory.mktemp("models")
    assert (
        run_tdrp(
            "fit-encoder",
            tiny_dataset,
            "-o",
            out / "enc.pt",
            "--step",
            "10",
            "--epochs",
            "2",
            "--hidden",
            "32",
            "--dim",
            "8",
        ).code
        == 0
    )
    result = run_tdrp("goals", out / "enc.pt", tiny_dataset, "-o", out / "goals.pt", "--clusters", "4", "--json")
    assert result.code == 0, result.stderr
    assert result.json()["centres"] == 4 and result.json()["states"] == 6
    result = run_tdrp("shape", out / "enc.pt", out / "goals.pt", "-o", out / "reward.pt", "--json")
    assert result.code == 0, result.stderr
    return out


def test_goals_from_initial_and_more_clusters_than_states(models, tiny_dataset, tmp_path):
    result = run_tdrp(
        "goals",
        models / "enc.pt",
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


def test_goals_need_a_successful_episode(models, tmp_path):
    failures = tmp_path / "fail.mcap"
    assert run_tdrp("collect", ENV, "--episodes", "2", "--max-steps", "5", "-o", failures).code == 0
    result = run_tdrp("goals", models / "enc.pt", failures, "-o", tmp_path / "g.pt")
    assert result.code == 2 and "no successful episode" in result.error_line()
    assert not (tmp_path / "g.pt").exists()


def test_reward_model_file_and_maze_preset(models, tiny_dataset):
    payload = torch.load(models / "reward.pt", weights_only=True)
    assert payload["format"] == "tdrp.reward" and payload["obs_dim"] == 10 and payload["form"] == "paper"
    assert payload["env_spec"] == "maze:umaze?start=random&distractors=2" and payload["preset"] == "maze"
    goals = torch.load(models / "goals.pt", weights_only=True)
    assert payload["lambda"] == pytest.approx(0.5 / goals["start_distance"])  # lambda * d(s_0) = 0.5
    model = RewardModel.load(models / "reward.pt")
    data = load_dataset(tiny_dataset)
    states = data.episode_states(0)
    d = model.distance(states)
    rewards = data.rewards[data.episode_slice(0)].astype(np.float64)
    assert np.allclose(model.shape(rewards, d[:-1], d[1:]), rewards - model.lam * d[1:])


def test_explain_and_potential_form_telescopes(models, tiny_dataset, tmp_path):
    result = run_tdrp(
        "shape",
        models / "enc.pt",
        models / "goals.pt",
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
    text = run_tdrp("shape", "--explain", models / "reward.pt", tiny_dataset)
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
def test_bad_shape_options(models, tmp_path, args, problem):
    result = run_tdrp("shape", models / "enc.pt", models / "goals.pt", "-o", tmp_path / "r.pt", *args)
    assert result.code == 2 and problem in result.error_line()
    assert not (tmp_path / "r.pt").exists()


def test_shape_refuses_goals_of_another_encoder(models, tiny_dataset, tmp_path):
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
    result = run_tdrp("shape", tmp_path / "other.pt", models / "goals.pt", "-o", tmp_path / "r.pt")
    assert result.code == 2 and "another encoder" in result.error_line()


def test_preset_door_is_the_papers(models, tmp_path):
    result = run_tdrp(
        "shape", models / "enc.pt", models / "goals.pt", "-o", tmp_path / "r.pt", "--preset", "Door", "--json"
    )
    assert result.code == 0 and result.json()["lambda"] == 0.05


def test_wrapper_batches_and_uses_the_terminal_state(models):
    model = RewardModel.load(models / "reward.pt")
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


def test_train_writes_a_complete_run_directory(models, tmp_path):
    run = tmp_path / "run"
    result = run_tdrp(
        "train",
        ENV,
        "-o",
        run,
        "--reward-model",
        models / "reward.pt",
        "--timesteps",
        "1024",
        "--checkpoint-every",
        "512",
        *TINY_PPO,
        "--json",
    )
    assert result.code == 0, result.stderr
    summary = result.json()
    assert summary["timesteps"] == 1024 and summary["shaped_return"] < summary["raw_return"]
    files = RunDir(run)
    config = json.loads(files.config.read_text())
    assert config["reward"]["lambda"] > 0 and config["learner"]["n_steps"] == 64 and config["preset"] == "maze"
    assert files.command.read_text().startswith("tdrp train")
    assert "stable-baselines3" in json.loads(files.versions.read_text())
    assert sorted((run / "checkpoints").iterdir()) == [files.checkpoint(1024), files.checkpoint(512)]
    assert list(run.glob("events.out.tfevents*"))
    header = files.progress.read_text().splitlines()[0]
    assert "tdrp/success_rate" in header and "tdrp/shaped_return" in header and "tdrp/raw_return" in header
    assert PPO.load(files.policy).num_timesteps == 1024  # plain SB3 loads it
    evaluation = run_tdrp("evaluate", ENV, files.policy, "--episodes", "2", "--json")
    assert evaluation.code == 0, evaluation.stderr
    distances = {"start_distance", "final_distance", "least_distance", "failed_end_fraction"}
    assert set(evaluation.json()) == {"episodes", "success_rate", "mean_return", "mean_length"} | distances
    assert all(evaluation.json()[k] is None for k in distances)  # no reward model, no distances
    judged = run_tdrp(
        "evaluate", ENV, files.policy, "--episodes", "2", "--reward-model", models / "reward.pt", "--json"
    )
    assert judged.code == 0, judged.stderr
    where = judged.json()
    assert 0 <= where["least_distance"] <= min(where["start_distance"], where["final_distance"])
    assert where["failed_end_fraction"] is None or where["failed_end_fraction"] >= 0
    other = run_tdrp("evaluate", "maze:umaze", files.policy, "--reward-model", models / "reward.pt")
    assert other.code == 2 and "reward.pt: the reward model takes 10-d observations" in other.error_line()
    again = run_tdrp("train", ENV, "-o", run, "--timesteps", "1024")
    assert again.code == 2 and "already holds files" in again.error_line()


def test_resume_after_kill_9(tmp_path):
    run = tmp_path / "run"
    args = ["train", ENV, "-o", str(run), "--timesteps", "20000", "--checkpoint-every", "1024", *TINY_PPO]
    proc = subprocess.Popen([*tdrp_command(), *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    files = RunDir(run)
    while time.time() < deadline and len(list(files.checkpoints.glob("*.zip"))) < 2:
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert not files.policy.exists()
    result = run_tdrp(
        "train", ENV, "-o", run, "--timesteps", "4096", "--checkpoint-every", "1024", *TINY_PPO, "--resume", "--json"
    )
    assert result.code == 0, result.stderr
    assert result.json()["timesteps"] == 4096 and PPO.load(files.policy).num_timesteps == 4096
    curve = np.loadtxt(files.curve, delimiter=",", skiprows=1, ndmin=2)
    assert curve[-1, 0] == 4096 and len(list(run.glob("config.resume-*.json"))) == 1
    # the resumed run goes on from its checkpoint: no row after it kept, counts carried over
    assert (np.diff(curve[:, 0]) > 0).all() and (np.diff(curve[:, 1]) >= 0).all()
    episodes = np.loadtxt(files.episode_log, delimiter=",", skiprows=1, ndmin=2)
    assert curve[-1, 1] == len(episodes) and (np.diff(episodes[:, 0]) >= 0).all()


def test_resume_continues_the_run_as_recorded_and_refuses_contradictions(models, tmp_path):
    run, reward = tmp_path / "run", models / "reward.pt"
    first = ["train", ENV, "-o", run, "--reward-model", reward, "--timesteps", "256", *TINY_PPO]
    assert run_tdrp(*first, "--checkpoint-every", "256").code == 0
    refused = {
        "ENV": ("maze:umaze?distractors=3",),
        "--seed": (ENV, "--seed", "7"),
        "--n-steps": (ENV, "--n-steps", "32"),
        "--algo": (ENV, "--algo", "sac"),
        "--preset": (ENV, "--preset", "paper"),
    }
    for flag, given in refused.items():
        result = run_tdrp("train", *given, "-o", run, "--resume")
        assert result.code == 2 and result.error_line().startswith(f"tdrp: error: {flag} "), (flag, result.stderr)
        assert "was started with" in result.error_line()
    other = tmp_path / "other.pt"
    assert run_tdrp("shape", models / "enc.pt", models / "goals.pt", "-o", other, "--lambda", "0.5").code == 0
    result = run_tdrp("train", ENV, "-o", run, "--resume", "--reward-model", other)
    assert result.code == 2 and "not the reward model the run" in result.error_line()
    moved = tmp_path / "moved.pt"
    moved.write_bytes(reward.read_bytes())  # the same model elsewhere: the run goes on with it
    resumed = run_tdrp("train", ENV, "-o", run, "--resume", "--reward-model", moved, "--timesteps", "384", "--json")
    assert resumed.code == 0, resumed.stderr
    assert resumed.json()["timesteps"] == 384
    record = json.loads(next(run.glob("config.resume-*.json")).read_text())
    assert record["learner"]["num_envs"] == 2 and record["learner"]["n_steps"] == 64  # the run's, not the defaults
    assert record["reward"]["sha256"] == json.loads(RunDir(run).config.read_text())["reward"]["sha256"]
    bare = tmp_path / "bare"
    assert run_tdrp("train", ENV, "-o", bare, "--timesteps", "128", *TINY_PPO).code == 0
    result = run_tdrp("train", ENV, "-o", bare, "--resume", "--reward-model", reward)
    assert result.code == 2 and result.error_line().startswith("tdrp: error: --reward-model ")


def test_train_keeps_the_policy_of_the_best_success_rate(tmp_path):
    run = tmp_path / "run"
    env = "maze:umaze?start=random&max_steps=10"  # short episodes, some starting in the goal cell
    result = run_tdrp("train", env, "-o", run, "--timesteps", "3072", *TINY_PPO, "--json")
    assert result.code == 0, result.stderr
    summary, files = result.json(), RunDir(run)
    curve = np.loadtxt(files.curve, delimiter=",", skiprows=1, ndmin=2)
    full = curve[curve[:, 1] >= 100]  # rows whose 100-episode window is full
    assert len(full) and summary["best_success_rate"] == pytest.approx(full[:, 2].max())
    assert summary["best_at"] == int(full[np.argmax(full[:, 2]), 0])
    assert files.read_best()["timesteps"] == summary["best_at"]
    assert summary["best_policy"] == str(files.best_policy)
    assert PPO.load(files.best_policy).num_timesteps == summary["best_at"]
    assert run_tdrp("evaluate", env, files.best_policy, "--episodes", "2").code == 0


def test_train_refuses_potential_shaping_made_for_another_discount(models, tmp_path):
    """Potential-based shaping keeps the optimal policy only with the learner's own gamma."""
    potential = tmp_path / "potential.pt"
    made = run_tdrp("shape", models / "enc.pt", models / "goals.pt", "--form", "potential", "-o", potential)
    assert made.code == 0, made.stderr
    result = run_tdrp("train", ENV, "-o", tmp_path / "run", "--reward-model", potential, "--gamma", "0.95")
    assert result.code == 2 and "gamma 0.99" in result.error_line() and "0.95" in result.error_line()
    assert not (tmp_path / "run").exists()


def test_train_refuses_a_reward_model_of_another_env(models, tmp_path):
    result = run_tdrp("train", "maze:umaze", "-o", tmp_path / "run", "--reward-model", models / "reward.pt")
    assert result.code == 2 and "10-d observations" in result.error_line()
    assert not (tmp_path / "run").exists()


def test_online_and_skill_chaining(models, tiny_dataset, tmp_path):
    first = tmp_path / "first"
    result = run_tdrp("train", ENV, "-o", first, "--timesteps", "1024", "--online", *TINY_PPO, "--json")
    assert result.code == 0, result.stderr
    assert "tdrp/online_updates" in RunDir(first).progress.read_text().splitlines()[0]
    assert (
        run_tdrp("goals", models / "enc.pt", tiny_dataset, "-o", tmp_path / "chain.pt", "--from", "initial").code == 0
    )
    assert run_tdrp("shape", models / "enc.pt", tmp_path / "chain.pt", "-o", tmp_path / "chain-reward.pt").code == 0
    second = tmp_path / "second"
    result = run_tdrp(
        "train",
        ENV,
        "-o",
        second,
        "--timesteps",
        "512",
        "--init-policy",
        RunDir(first).policy,
        "--reward-model",
        tmp_path / "chain-reward.pt",
        *TINY_PPO,
        "--json",
    )
    assert result.code == 0, result.stderr
    config = json.loads(RunDir(second).config.read_text())
    assert config["init_policy"].endswith("policy.zip") and config["reward"]["mode"] == "chain"
    wrong = run_tdrp(
        "train",
        ENV,
        "-o",
        tmp_path / "third",
        "--timesteps",
        "512",
        "--init-policy",
        RunDir(first).policy,
        *TINY_PPO[:-1],
        "64,64",
    )
    assert wrong.code == 2 and "does not match --net-arch" in wrong.error_line()
    assert not (tmp_path / "third").exists()  # validated before anything is written: a retry is not blocked


@pytest.mark.parametrize(
    "args,problem",
    [
        (["--timesteps", "0"], "--timesteps must be >= 1"),
        (["--preset", "fast"], "unknown PPO preset"),
        (["--lr", "-1"], "--lr must be > 0"),
        (["--vec-env", "threads"], "--vec-env"),
    ],
)
def test_bad_train_options(tmp_path, args, problem):
    result = run_tdrp("train", "maze:umaze", "-o", tmp_path / "run", *args)
    assert result.code == 2 and problem in result.error_line()
    assert not (tmp_path / "run").exists()


def test_evaluate_errors(tmp_path):
    result = run_tdrp("evaluate", "maze:umaze", tmp_path / "none.zip")
    assert result.code == 2 and "no such policy file" in result.error_line()


def test_curves_plots_runs(tmp_path):
    run = tmp_path / "run"
    assert run_tdrp("train", "maze:umaze", "-o", run, "--timesteps", "256", *TINY_PPO).code == 0
    result = run_tdrp("curves", run, "-o", tmp_path / "c.png", "--title", "t")
    assert result.code == 0, result.stderr
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = run_tdrp("curves", tmp_path, "-o", tmp_path / "d.png")
    assert bad.code == 2 and "no curve.csv" in bad.error_line()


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


def test_online_qrl_trains_on_the_logged_and_the_policys_episodes(models, tiny_dataset, tmp_path):
    run = tmp_path / "run"
    result = run_tdrp(
        "train", ENV, "-o", run, "--timesteps", "1024", "--reward-model", models / "reward.pt", "--online",
        "--online-method", "qrl", "--online-data", tiny_dataset, *TINY_PPO, "--json",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    config = json.loads((run / "config.json").read_text())
    assert config["online_options"] == {"method": "qrl", "data": [str(tiny_dataset)]}
    updates = [row.split(",") for row in (run / "progress.csv").read_text().splitlines()]
    column = updates[0].index("tdrp/online_updates")
    assert max(float(r[column]) for r in updates[1:] if r[column]) >= 1  # every 4 rollouts, once an episode ended
    initial, online = RewardModel.load(models / "reward.pt"), RewardModel.load(run / "reward-online.pt")
    states = load_dataset(tiny_dataset).obs
    assert not np.allclose(initial.encoder.encode(states), online.encoder.encode(states))
    assert online.lam > 0 and online.centres.shape[1] == initial.centres.shape[1]


def test_online_option_errors_name_the_problem_and_write_nothing(models, tmp_path):
    other_env = tmp_path / "8d.mcap"
    assert run_tdrp("collect", "maze:umaze", "--episodes", "1", "--max-steps", "5", "-o", other_env).code == 0
    cases = [
        (["--online", "--online-data", tmp_path / "nope.mcap"], "nope.mcap"),
        (["--online", "--online-data", other_env], "8d.mcap: 8-d observations, the env gives 10-d"),
        (["--online", "--online-method", "bogus"], "--online-method must be one of tdrp, qrl"),
        (["--online-method", "qrl"], "--online-method: only with --online"),
    ]
    for i, (args, message) in enumerate(cases):
        result = run_tdrp("train", ENV, "-o", tmp_path / f"run{i}", "--timesteps", "512", *args)
        assert result.code == 2 and message in result.error_line(), result.stderr
        assert not (tmp_path / f"run{i}").exists()


def test_squash_bounds_the_policy_and_is_recorded_only_when_set(tmp_path):
    run = tmp_path / "run"
    result = run_tdrp("train", ENV, "-o", run, "--timesteps", "256", "--squash", "--log-std-init", "-1", *TINY_PPO)
    assert result.code == 0, result.stderr
    files = RunDir(run)
    learner = json.loads(files.config.read_text())["learner"]
    assert learner["squash"] is True and learner["log_std_init"] == -1.0 and learner["clip_mean"] == 2.0
    model = load_policy(files.policy, make_env(ENV))
    assert model.use_sde and model.policy.squash_output
    assert isinstance(model.policy, ClippedMeanPolicy) and model.policy.clip_mean == 2.0
    plain = tmp_path / "plain"
    assert run_tdrp("train", ENV, "-o", plain, "--timesteps", "128", *TINY_PPO).code == 0
    recorded = json.loads(RunDir(plain).config.read_text())["learner"]
    assert not {"squash", "log_std_init", "clip_mean"} & set(recorded)  # as records made before them


def test_a_squashed_mean_is_clipped_where_tanh_still_moves(tmp_path):
    """A mean far past the bounds is held at the clip: the deterministic action is tanh(2), not 1,
    and the log-probability of a saturated action stays finite, so PPO's ratio cannot overflow."""
    run = tmp_path / "run"
    assert run_tdrp("train", ENV, "-o", run, "--timesteps", "128", "--squash", *TINY_PPO).code == 0
    env = make_env(ENV)
    policy = load_policy(RunDir(run).policy, env).policy
    with torch.no_grad():
        policy.action_net.bias.fill_(50.0)  # what an unclipped mean drifts to
    obs = torch.as_tensor(env.reset(seed=0)[0][None])
    action, _ = policy.predict(obs.numpy(), deterministic=True)
    np.testing.assert_allclose(action, np.tanh(2.0), rtol=1e-5)
    _, log_prob, _ = policy.evaluate_actions(obs, torch.ones(1, 2))
    assert torch.isfinite(log_prob).all()


def test_a_squashed_run_recorded_before_the_clip_resumes_unclipped(tmp_path):
    """`--clip-mean 0` records a squashed run as records made before the clip existed read (no
    clip_mean), and such a run resumes as it was made: unclipped, with SB3's own policy class."""
    run = tmp_path / "run"
    args = ("train", ENV, "-o", run, "--squash", "--clip-mean", "0", "--checkpoint-every", "64", *TINY_PPO)
    assert run_tdrp(*args, "--timesteps", "128").code == 0
    assert "clip_mean" not in json.loads(RunDir(run).config.read_text())["learner"]
    result = run_tdrp("train", ENV, "-o", run, "--resume", "--timesteps", "256")
    assert result.code == 0, result.stderr
    policy = load_policy(RunDir(run).policy, make_env(ENV)).policy
    assert type(policy).__name__ == "ActorCriticPolicy" and policy.squash_output


def test_a_diverging_online_update_is_undone_and_the_reward_kept(tiny_dataset):
    """An online encoder update whose loss or weights go non-finite must not end (or poison) the
    policy's run: the update is undone, a warning says so, the next update starts from good weights."""
    from stable_baselines3.common.logger import configure

    from tdrp_cli.encoder.fit import FitConfig, Trainer
    from tdrp_cli.errors import TdrpWarning
    from tdrp_cli.rl.online import OnlineTDRP, logged_episodes

    data = logged_episodes((str(tiny_dataset),), 10)
    callback = OnlineTDRP(env=None, initial=None, options={"method": "tdrp", "step": 2, "epochs": 3})
    callback.model = types.SimpleNamespace(logger=configure(None, []))  # what a learner gives its callbacks
    callback.trainer = Trainer(FitConfig(method="tdrp", step=2, lr=1e30, hidden=(16,), dim=4), data, None)
    before = {k: v.clone() for k, v in callback.trainer.encoder.state_dict().items()}
    with pytest.warns(TdrpWarning, match="diverged"):
        assert callback._update_encoder(data) is False
    after = callback.trainer.encoder.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before) and callback.diverged == 1
    callback.trainer.optimizer.param_groups[0]["lr"] = 1e-3
    assert callback._update_encoder(data) is True  # the next update, at a sane rate, goes on from the good weights


def test_a_policy_gone_nan_is_one_line_and_keeps_the_run(tmp_path):
    run = tmp_path / "run"
    result = run_tdrp("train", ENV, "-o", run, "--timesteps", "4096", *TINY_PPO, "--lr", "1e10")
    assert result.code == 2 and "Traceback" not in result.stderr, result.stderr
    assert result.error_line().startswith(f"tdrp: error: {run}: the policy's weights became non-finite")
    summary = json.loads(RunDir(run).summary.read_text())
    assert summary["diverged_at"] == summary["timesteps"] < 4096 and not summary["interrupted"]
    assert not RunDir(run).policy.exists() and RunDir(run).curve.exists()
