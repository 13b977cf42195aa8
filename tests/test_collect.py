"""`tdrp collect`, `info` and `recover`, run as real commands."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import numpy as np
from conftest import run_tdrp, tdrp_command
from mcap.reader import make_reader

from tdrp_cli.data.reader import load_dataset


def messages(path):
    """(topic, bytes) of every message, log times left out."""
    with open(path, "rb") as stream:
        return [(channel.topic, message.data) for _, channel, message in make_reader(stream).iter_messages()]


def test_collect_then_info(tiny_dataset):
    info = run_tdrp("info", tiny_dataset, "--json")
    assert info.code == 0, info.stderr
    summary = info.json()
    assert summary["episodes"] == 6 and summary["obs_dim"] == 10 and summary["action_dim"] == 2
    assert summary["success_rate"] == 1.0 and summary["env_specs"] == ["maze:umaze?start=random&distractors=2"]
    assert summary["policies"] == ["expert"]
    data = load_dataset(tiny_dataset)
    assert summary["steps"] == data.num_steps
    assert data.terminated[data.episode_starts + data.episode_lengths - 1].all()  # success ends each episode
    text = run_tdrp("info", tiny_dataset)
    assert "success rate   100.0% (6/6)" in text.stdout


def test_collect_json_summary_and_stderr_progress(tmp_path):
    result = run_tdrp(
        "collect", "maze:umaze", "--episodes", "2", "--max-steps", "30", "-o", tmp_path / "r.mcap", "--json"
    )
    assert result.code == 0
    summary = result.json()
    assert summary["episodes"] == 2 and summary["steps"] == 60 and summary["success_rate"] == 0.0
    assert "collect" in result.stderr  # progress goes to stderr, stdout holds only the JSON


def test_same_seed_same_messages_whatever_the_workers(tmp_path):
    args = ["maze:medium?start=random&distractors=1", "--policy", "expert", "--episodes", "4", "--seed", "11"]
    assert run_tdrp("collect", *args, "-o", tmp_path / "a.mcap").code == 0
    assert run_tdrp("collect", *args, "-o", tmp_path / "b.mcap").code == 0
    assert messages(tmp_path / "a.mcap") == messages(tmp_path / "b.mcap")
    assert run_tdrp("collect", *args, "--num-envs", "2", "-o", tmp_path / "par").code == 0
    shards = sorted((tmp_path / "par").glob("*.mcap"))
    assert [p.name for p in shards] == ["shard-000.mcap", "shard-001.mcap"]
    assert sum((messages(p) for p in shards), []) == messages(tmp_path / "a.mcap")
    parallel = load_dataset(tmp_path / "par")
    assert parallel.episode_ids.tolist() == [0, 1, 2, 3] and len(set(m.dataset_id for m in parallel.metas)) == 1
    other = run_tdrp("collect", *args[:-1], "12", "-o", tmp_path / "c.mcap")
    assert other.code == 0 and messages(tmp_path / "c.mcap") != messages(tmp_path / "a.mcap")


def test_random_policy_and_gym_family(tmp_path):
    result = run_tdrp("collect", "gym:CartPole-v1", "--episodes", "3", "-o", tmp_path / "cp.mcap", "--json")
    assert result.code == 0, result.stderr
    data = load_dataset(tmp_path / "cp.mcap")
    assert data.actions.shape[1] == 1 and set(np.unique(data.actions)) <= {0.0, 1.0}


def start(args, tmp_path):
    return subprocess.Popen(
        [*tdrp_command(), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path
    )


def wait_for_growth(path, minimum: int, timeout: float = 60) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.exists() and path.stat().st_size > minimum:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path} never grew past {minimum} bytes")


def test_sigint_finishes_the_file_cleanly(tmp_path):
    out = tmp_path / "s.mcap"
    proc = start(
        ["collect", "maze:large?start=random", "--policy", "expert", "--episodes", "100000", "-o", out], tmp_path
    )
    wait_for_growth(out.with_name("s.mcap.active"), 50_000)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert stdout.startswith("interrupted: recorded")
    assert out.exists() and not out.with_name("s.mcap.active").exists()
    data = load_dataset(out)
    assert data.num_episodes >= 1 and str(data.num_episodes) in stdout


def test_sigint_with_workers_keeps_every_shard(tmp_path):
    out = tmp_path / "p"
    proc = start(
        [
            "collect",
            "maze:large?start=random",
            "--policy",
            "expert",
            "--episodes",
            "100000",
            "--num-envs",
            "2",
            "-o",
            out,
        ],
        tmp_path,
    )
    for shard in ("shard-000", "shard-001"):
        wait_for_growth(out / f"{shard}.mcap.active", 20_000)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    data = load_dataset(out)
    assert len(data.shards) == 2 and data.num_episodes >= 2


def test_kill_9_then_recover_keeps_every_finished_episode(tmp_path):
    out = tmp_path / "k.mcap"
    args = ["collect", "maze:large?start=random", "--policy", "expert", "--episodes", "100000", "--seed", "4"]
    proc = start([*args, "-o", out], tmp_path)
    active = out.with_name("k.mcap.active")
    wait_for_growth(active, 100_000)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    broken = run_tdrp("info", active)
    assert broken.code == 2 and "truncated; run tdrp recover" in broken.error_line()
    fixed = tmp_path / "fixed.mcap"
    result = run_tdrp("recover", active, "-o", fixed, "--json")
    assert result.code == 0, result.stderr
    report = result.json()
    assert report["dropped_episodes"] <= 1 and not report["was_complete"]
    recovered = load_dataset(fixed)
    assert recovered.num_episodes == report["kept_episodes"] >= 5
    # every finished episode survives, byte for byte: the same as an uninterrupted run's first K
    reference = tmp_path / "ref.mcap"
    ref_args = [a if a != "100000" else str(report["kept_episodes"]) for a in args]
    assert run_tdrp(*ref_args, "-o", reference).code == 0
    assert messages(fixed) == messages(reference)


def test_recover_of_a_complete_file_keeps_everything(tiny_dataset, tmp_path):
    result = run_tdrp("recover", tiny_dataset, "-o", tmp_path / "copy.mcap", "--json")
    assert result.code == 0 and result.json()["was_complete"] and result.json()["kept_episodes"] == 6
    assert messages(tmp_path / "copy.mcap") == messages(tiny_dataset)


def test_truncated_file_at_any_cut_recovers_complete_episodes(tiny_dataset, tmp_path):
    raw = tiny_dataset.read_bytes()
    full = load_dataset(tiny_dataset)
    for cut in (len(raw) // 3, len(raw) // 2, len(raw) - 100):
        broken = tmp_path / f"cut{cut}.mcap"
        broken.write_bytes(raw[:cut])
        assert run_tdrp("info", broken).code == 2
        fixed = tmp_path / f"fixed{cut}.mcap"
        assert run_tdrp("recover", broken, "-o", fixed).code == 0
        data = load_dataset(fixed)
        assert 0 < data.num_episodes <= full.num_episodes
        assert np.array_equal(data.obs, full.obs[: data.num_steps])


def test_action_noise_makes_reproducible_demos_that_deviate_and_recover(tmp_path):
    """`--action-noise` perturbs the expert's actions (seeded, clipped to the bounds), records the
    noisy policy's name, and the expert still gets there; a bad value is one line, exit 2."""
    env, common = "maze:medium?start=random", ["--policy", "expert", "--episodes", "4", "--seed", "3"]
    paths = {name: tmp_path / f"{name}.mcap" for name in ("clean", "noisy", "again")}
    assert run_tdrp("collect", env, *common, "-o", paths["clean"]).code == 0
    for name in ("noisy", "again"):
        result = run_tdrp("collect", env, *common, "--action-noise", "0.5", "-o", paths[name])
        assert result.code == 0, result.stderr
    clean, noisy, again = (load_dataset(p) for p in paths.values())
    assert noisy.meta.policy == "expert+noise0.5" and clean.meta.policy == "expert"
    assert np.array_equal(noisy.actions, again.actions) and np.array_equal(noisy.obs, again.obs)
    first = min(clean.episode_lengths[0], noisy.episode_lengths[0])
    assert not np.array_equal(clean.actions[:first], noisy.actions[:first])
    assert np.abs(noisy.actions).max() <= 1.0 and noisy.episode_success.all()
    bad = run_tdrp("collect", env, "--action-noise", "-1", "-o", tmp_path / "bad.mcap")
    assert bad.code == 2 and "--action-noise must be in 0..2" in bad.error_line()
    assert not (tmp_path / "bad.mcap").exists()
