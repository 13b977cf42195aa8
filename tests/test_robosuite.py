"""robosuite tasks behind the tdrp env contract (short horizons keep these quick)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from conftest import run_tdrp

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.envs import make_env, make_expert
from tdrp_cli.errors import EnvSpecError
from tdrp_cli.rollout import rollout


@pytest.mark.parametrize(
    "task,obs_dim,action_dim",
    [("Door", 64, 7), ("Lift", 60, 7), ("Wipe", 55, 6), ("NutAssemblySquare", 64, 7), ("TwoArmPegInHole", 109, 12)],
)
def test_paper_tasks_build_with_the_contract(task, obs_dim, action_dim):
    env = make_env(f"robosuite:{task}?max_steps=3")
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (obs_dim,) == env.observation_space.shape
    assert env.action_space.shape == (action_dim,) and env.control_dt == pytest.approx(0.05)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(np.zeros(action_dim, np.float32))
        assert isinstance(info["success"], bool) and reward == 0.0  # sparse
    assert truncated and not terminated  # the horizon is a time-out, not a terminal state


def test_each_column_names_the_observable_robosuite_concatenated_there():
    env = make_env("robosuite:Door?max_steps=3")
    obs, _ = env.reset(seed=1)
    sources = env.get_wrapper_attr("column_sources")
    assert len(sources) == len(obs)
    assert sources[46 + 14 : 48 + 14] == ["robot0_gripper_qpos"] * 2  # after the 14 object columns
    observed = env.get_wrapper_attr("robosuite_env")._get_observations()
    runs = [name for k, name in enumerate(sources) if k == 0 or sources[k - 1] != name]
    assert np.allclose(np.concatenate([np.ravel(observed[name]) for name in runs]), obs, atol=1e-6)


def test_fit_encoder_ignores_columns_by_the_observable_behind_them(tmp_path):
    """robosuite's flat observation concatenates observables into `robot0_proprio-state[i]`:
    `--ignore-columns` may name them (`robot?_joint*`), so "the object state and the gripper's
    opening" needs no column indices."""
    data = tmp_path / "door.mcap"
    assert run_tdrp("collect", "robosuite:Door?max_steps=20", "--episodes", "2", "-o", data).code == 0
    tiny = ("--method", "tdrp", "--epochs", "1", "--hidden", "16", "--dim", "4", "--step", "2")
    fit = ["fit-encoder", data, "--json", *tiny]
    kept = run_tdrp(*fit, "-o", tmp_path / "grip.pt", "--ignore-columns", "robot?_joint*,robot?_eef*,*gripper_qvel")
    assert kept.code == 0, kept.stderr
    names = load_dataset(data).meta.obs_names
    read = [n for n in names if n not in kept.json()["ignored_columns"]]
    assert read == names[:14] + ["robot0_proprio-state[46]", "robot0_proprio-state[47]"]  # object state, fingers
    unknown = run_tdrp(*fit, "-o", tmp_path / "bad.pt", "--ignore-columns", "robot0_wrist*")
    assert unknown.code == 2 and "robot0_wrist* not among" in unknown.error_line()
    assert "or an observable: " in unknown.error_line() and "robot0_gripper_qpos" in unknown.error_line()
    assert not (tmp_path / "bad.pt").exists()


def test_reset_seed_reproduces_the_scene():
    env = make_env("robosuite:Lift?max_steps=5")
    first, _ = env.reset(seed=7)
    env.reset(seed=8)
    again, _ = env.reset(seed=7)
    assert np.array_equal(first, again)
    assert not np.array_equal(first, env.reset(seed=8)[0])


def test_lift_expert_collects_successful_episodes(tmp_path):
    result = run_tdrp("collect", "robosuite:Lift", "--policy", "expert", "--episodes", "2", "-o", tmp_path / "l.mcap")
    assert result.code == 0, result.stderr
    assert "robosuite" not in result.stderr.lower()  # its import-time chatter stays off stderr
    data = load_dataset(tmp_path / "l.mcap")
    assert data.episode_success.all() and data.terminated[-1]


@pytest.mark.parametrize(
    "options,ends_at_success",
    [("", True), ("&reward_shaping=True", False), ("&reward_shaping=True&terminate_on_success=true", True)],
)
def test_robosuite_s_dense_reward_runs_its_episodes_to_the_horizon(tmp_path, options, ends_at_success):
    """Ended at a success, robosuite's dense reward pays more for hovering by the goal than for
    reaching it, so with it (and unless told) a success does not end the episode."""
    out = tmp_path / "door.mcap"
    env = f"robosuite:Door?max_steps=200{options}"
    assert run_tdrp("collect", env, "--policy", "expert", "--episodes", "1", "--seed", "0", "-o", out).code == 0
    data = load_dataset(out)
    assert data.success.any()  # the expert opens the door in about 140 steps
    assert (len(data.success) < 200) == ends_at_success, len(data.success)


def test_bad_robosuite_specs():
    with pytest.raises(EnvSpecError, match="valid tasks: Door"):
        make_env("robosuite:Dance")
    with pytest.raises(EnvSpecError, match="bad option"):
        make_env("robosuite:Lift?robots=Nobody")
    with pytest.raises(EnvSpecError, match="no scripted expert"):
        make_expert(make_env("robosuite:Stack?max_steps=2"))
    with pytest.raises(EnvSpecError, match="one arm"):  # a bimanual robot: two arms in one robot's action
        make_expert(make_env("robosuite:Lift?robots=Baxter&max_steps=2"))
    with pytest.raises(EnvSpecError, match="initialization_noise=3 in robosuite:Door.*expected 0 to 1"):
        make_env("robosuite:Door?initialization_noise=3")


def test_initialization_noise_spreads_the_arm_s_starts():
    """`initialization_noise=0.3` is Gaussian noise of 0.3 rad on the initial joints (robosuite's
    default: 0.02), so the starts, and demos from them, cover more of the arm's states."""

    def joint_spread(spec: str) -> float:
        env = make_env(spec)
        suite = env.get_wrapper_attr("robosuite_env")
        joints = []
        for seed in range(8):
            env.reset(seed=seed)
            joints.append(np.array(suite.sim.data.qpos[suite.robots[0]._ref_joint_pos_indexes]))
        return float(np.std(joints, axis=0).mean())

    default, noisy = (
        joint_spread("robosuite:Door?max_steps=2"),
        joint_spread("robosuite:Door?max_steps=2&initialization_noise=0.3"),
    )
    assert default < 0.05 < 0.15 < noisy


@pytest.mark.parametrize("task,action_dim", [("NutAssemblySquare", 7), ("Wipe", 6), ("TwoArmPegInHole", 12)])
def test_new_experts_act_in_bounds(task, action_dim):
    """A few steps of each expert (Wipe: arm only; TwoArmPegInHole: both arms, no grippers)."""
    env = make_env(f"robosuite:{task}?max_steps=5")
    episode = rollout(env, make_expert(env), 0, 0)
    assert episode.actions.shape == (5, action_dim)
    assert np.isfinite(episode.actions).all() and (np.abs(episode.actions) <= 1.0).all()


def test_nut_expert_starts_over_once_the_nut_is_not_in_hand():
    env = make_env("robosuite:NutAssemblySquare?max_steps=5")
    expert = make_expert(env)
    obs, _ = env.reset(seed=0)
    expert.reset(0)
    expert._index = 3  # carrying the nut, while the hand is still where it started
    expert.act(obs)
    assert expert._index == 0


@pytest.mark.slow
@pytest.mark.parametrize(
    "task,threshold",
    # All five measured 20/20 on seeds 0-19; 0.6 is the target, with room for physics changes.
    [("Lift", 0.6), ("Door", 0.6), ("NutAssemblySquare", 0.6), ("Wipe", 0.6), ("TwoArmPegInHole", 0.6)],
)
def test_scripted_expert_success_rate(task, threshold):
    env = make_env(f"robosuite:{task}")
    expert = make_expert(env)
    successes = sum(bool(rollout(env, expert, seed, seed).success.any()) for seed in range(20))
    assert successes / 20 >= threshold


@pytest.mark.slow
def test_door_training_with_a_reward_model_from_expert_demos(tmp_path):
    """Expert demos -> encoder -> goals -> reward model -> a short PPO run -> evaluate, all real commands."""
    data = tmp_path / "door.mcap"
    collected = run_tdrp(
        "collect", "robosuite:Door", "--policy", "expert", "--episodes", "6", "--seed", "0", "-o", data, "--json"
    )
    assert collected.code == 0, collected.stderr
    assert collected.json()["episodes"] == 6 and not collected.json()["interrupted"]
    info = run_tdrp("info", data, "--json")
    assert info.code == 0, info.stderr
    info = info.json()
    assert info["episodes"] == 6 and info["successes"] >= 1 and 0 < info["success_rate"] <= 1
    assert info["obs_dim"] == 64 and info["env_specs"] == ["robosuite:Door"]

    enc, goals, reward = tmp_path / "enc.pt", tmp_path / "goals.pt", tmp_path / "reward.pt"
    fitted = run_tdrp("fit-encoder", data, "-o", enc, "--step", "10", "--epochs", "30", "--json")
    assert fitted.code == 0, fitted.stderr
    assert enc.exists()
    clustered = run_tdrp("goals", enc, data, "-o", goals, "--clusters", "3", "--json")
    assert clustered.code == 0, clustered.stderr
    assert clustered.json()["centres"] == 3 and clustered.json()["states"] == info["successes"]
    shaped = run_tdrp("shape", enc, goals, "-o", reward, "--preset", "Door", "--json")
    assert shaped.code == 0, shaped.stderr
    assert shaped.json()["lambda"] == 0.05 and shaped.json()["obs_dim"] == 64

    run = tmp_path / "run"
    trained = run_tdrp(
        "train",
        "robosuite:Door",
        "-o",
        run,
        "--reward-model",
        reward,
        "--timesteps",
        "2048",
        "--num-envs",
        "2",
        "--seed",
        "0",
        "--json",
        timeout=1200,
    )
    assert trained.code == 0, trained.stderr
    summary = trained.json()
    assert summary["timesteps"] == 2048 and not summary["interrupted"]
    assert summary["episodes"] >= 4  # each env runs 1024 steps with a 500-step horizon
    assert 0.0 <= summary["success_rate"] <= 1.0
    assert summary["steps_per_second"] > 0
    assert (run / "policy.zip").exists()
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == "paper" and config["learner"]["n_steps"] == 32 and config["learner"]["num_envs"] == 2
    assert config["reward"]["lambda"] == 0.05
    assert config["learner_used"]["batch_size"] == 64  # the preset's 512, capped at n_steps * num_envs
    with open(run / "curve.csv", newline="") as stream:
        curve = list(csv.DictReader(stream))
    assert len(curve) == 32 and int(curve[-1]["timesteps"]) == 2048  # one row per 64-step rollout
    with open(run / "progress.csv", newline="") as stream:
        progress = list(csv.DictReader(stream))
    assert progress and all(float(row["time/fps"]) > 0 for row in progress)
    assert 0.0 <= float(progress[-1]["tdrp/success_rate"]) <= 1.0

    evaluated = run_tdrp("evaluate", "robosuite:Door", run / "policy.zip", "--episodes", "2", "--json", timeout=600)
    assert evaluated.code == 0, evaluated.stderr
    result = evaluated.json()
    assert result["episodes"] == 2 and 0.0 <= result["success_rate"] <= 1.0
