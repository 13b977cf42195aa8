"""`make bench-robosuite` in miniature: demos, encoders, reward models, SAC and PPO runs and their
evaluations on real robosuite Door, tiny; the report and its figure; a second run reuses the cache."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest
from conftest import ROOT

from bench.lib.markdown import malformed


def _bench(tmp_path, *args):
    env = {**os.environ, "TDRP_BENCH_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "bench.bench_robosuite", "--smoke", "--tasks", "Door", *args]
    return subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)


def test_smoke_runs_every_arm_kind_and_reports(tmp_path):
    results = tmp_path / "ROBOSUITE.md"
    arms = "sac-model,sac-model-play,sac-model-object-support,sac-dense-horizon,ppo-sparse"
    arms += ",sac-model-object-support-dreamer,ppo-bipars-object-support"  # a baseline encoder, BiPaRS
    proc = _bench(tmp_path, "--arms", arms, "--results", str(results))
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = results.read_text()
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| ") and "seed" in line}
    assert set(rows) == {
        "SAC, reward model (qrl) (1 seed)",
        "SAC, reward model (qrl on demos and random play) (1 seed)",
        "SAC, reward model (qrl on the object state, guarded by the demos) (1 seed)",
        "SAC, robosuite's dense reward, episodes to the horizon (as robosuite's) (1 seed)",
        "PPO (Table 3), sparse reward (1 seed)",
        "SAC, reward model (dreamer on the object state, guarded by the demos) (1 seed)",
        "PPO (Table 3), BiPaRS on that reward model (a learned weight z_phi) (1 seed)",
    }, rows
    assert "not run yet" in text  # the arms not asked for are listed, not invented
    assert not malformed(text)  # every row as wide as the header, its separator and the arms not run too
    assert "BiPaRS's learned weight z_phi" in text and "PPO (Table 3), BiPaRS on that reward model (a learned" in text
    # and their reward models not built: the paper's loss fits an encoder no run asked for
    encoders = {p.name.split("-")[1] for p in (tmp_path / "cache" / "robosuite" / "encoders").glob("*.pt")}
    assert encoders == {"qrl", "dreamer"}, encoders  # qrl, qrl-play, qrl-object and dreamer-object
    assert (tmp_path / "results" / "robosuite-door.png").read_bytes()[:4] == b"\x89PNG"
    # where the reward-model arm's policy ends, in its distance and off the demos, and its picture
    models = ("qrl", "qrl on demos and random play", "qrl on the object state, guarded by the demos")
    for model in (*models, "dreamer on the object state, guarded by the demos"):
        head = f"- SAC, reward model ({model}), seed 0, final:"
        (stall,) = [line for line in text.splitlines() if line.startswith(head)]
        assert "of 3 succeed" in stall and "from the nearest demo state" in stall, stall
        assert "(the demos' own: " in stall, stall  # judged beside its own demos' spread
    assert (tmp_path / "results" / "robosuite-door-stall.png").read_bytes()[:4] == b"\x89PNG"
    rows_before = dict(rows)
    started = time.perf_counter()
    again = _bench(tmp_path, "--arms", arms, "--results", str(results))
    assert again.returncode == 0, again.stderr[-3000:]
    assert time.perf_counter() - started < 60  # every demo set, encoder, run and evaluation came from the cache
    assert again.stdout.count("(0 s)") == 7, again.stdout

    # a run cut off (interrupted, to resume) is reported as far as it got, marked as under way
    (run,) = (tmp_path / "cache" / "robosuite" / "runs").glob("Door-sac-dense-horizon-seed0-*")
    assert "terminate_on_success=false" in json.loads((run / "config.json").read_text())["env"]  # robosuite's own
    summary = json.loads((run / "summary.json").read_text())
    (run / "summary.json").write_text(json.dumps(summary | {"interrupted": True}))
    header, *rows = (run / "curve.csv").read_text().splitlines()
    kept = rows[: max(1, len(rows) // 2)]
    (run / "curve.csv").write_text("\n".join([header, *kept]) + "\n")
    reached = float(kept[-1].split(",")[0])
    report = _bench(tmp_path, "--arms", arms, "--parts", "report", "--results", str(results))
    assert report.returncode == 0, report.stderr[-3000:]
    dense = "| SAC, robosuite's dense reward, episodes to"
    (row,) = [line for line in results.read_text().splitlines() if line.startswith(dense)]
    assert f"under way, at {reached / 1000:.0f}k" in row and "after the run" in row, row

    # the cache lost (a new machine): the report keeps every run's figures from the run record,
    # the dense run's as it finished, not as it was cut (the record keeps the furthest); a run
    # recorded under another name of its arm and seed (its reward model keyed otherwise) is kept too;
    # the stall lines from the stall record; and it fits no encoder and records no demos to say so
    stall_lines = [line for line in results.read_text().splitlines() if line.startswith("- ")]
    assert len(stall_lines) == 5, stall_lines  # the four SAC reward models and BiPaRS
    shutil.rmtree(tmp_path / "cache" / "robosuite")
    record_path = tmp_path / "results" / "robosuite-runs.json"
    assert str(tmp_path) not in record_path.read_text()  # committed beside the report: no path of this machine
    record = json.loads(record_path.read_text())
    (dense,) = [name for name in record if name.startswith("Door-sac-dense-horizon-seed0-")]
    record["Door-sac-dense-horizon-seed0-0123456789ab"] = record.pop(dense)
    record_path.write_text(json.dumps(record))
    fresh = _bench(tmp_path, "--arms", arms, "--parts", "report", "--results", str(results))
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    lines = results.read_text().splitlines()
    after = {line.split("|")[1].strip(): line for line in lines if line.startswith("| ") and "seed" in line}
    for label, line in rows_before.items():
        renamed = ", seed 0 under an earlier name" if "horizon" in label else ""
        kept = after[label[:-1] + "; 1 from the run record, its cache lost" + renamed + ")"]
        assert kept.split("|")[2:] == line.split("|")[2:], (line, kept)
    assert [line for line in lines if line.startswith("- ")] == stall_lines
    assert not (tmp_path / "cache" / "robosuite" / "encoders").exists()
    assert not (tmp_path / "cache" / "robosuite" / "data").exists()


def test_throughput_smoke_measures_every_column_and_checks_identity():
    command = [sys.executable, "-m", "bench.bench_robosuite_speed", "--smoke"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert any(line.strip().startswith("MuJoCo mj_step alone") for line in lines), proc.stdout
    trials = [line for line in lines if "lite_physics off" in line or "observables once per step" in line]
    assert len(trials) == 2 and all("bit-identical" in line for line in trials), proc.stdout
    assert any("tdrp collect" in line and "overhead" in line for line in lines), proc.stdout


def test_a_runs_speed_is_its_latest_stretch_after_learning_starts(tmp_path):
    from bench.bench_robosuite import run_speed
    from tdrp_cli.rl.run_dir import RunDir

    run = RunDir(tmp_path)
    assert run_speed(run) is None  # nothing logged yet
    header = "time/fps,time/time_elapsed,time/total_timesteps,train/n_updates,tdrp/success_rate\n"
    # as SB3's SAC logs: the random steps before learning_starts have no updates and run fast, the
    # rows after them 40 env steps and 40 updates a second
    rows = ["900,1,1000,,0.0", "900,3,3000,,0.0", "100,23,4000,700,0.0", "50,123,8000,4700,0.0"]
    rows.append("45,223,12000,8700,0.1")
    run.progress.write_text(header + "\n".join(rows) + "\n")
    assert run_speed(run) == {"env_steps_per_s": 40.0, "updates_per_s": 40.0}
    run.progress.write_text(header + rows[0] + "\n")
    assert run_speed(run) is None


def test_success_at_a_mark_some_seeds_have_not_reached_has_no_mean():
    import numpy as np

    from bench.bench_robosuite import _rates_at

    def curve(last: int, success: float) -> dict:
        steps = np.arange(1000, last + 1, 1000, dtype=float)
        return {"timesteps": steps, "success_rate": np.where(steps >= 50_000, success, 0.0)}

    curves = [curve(72_000, 1.0), curve(120_000, 0.9), curve(110_000, 0.5)]
    assert _rates_at(curves, [72_000, 120_000, 110_000], 100_000) == "100% at 72k / 90% / 50%"
    assert _rates_at(curves, [72_000, 120_000, 110_000], 60_000) == "80% (100%/90%/50%)"
    assert _rates_at(curves, [72_000, 120_000, 110_000], 200_000) == "not reached yet"
    assert _rates_at(curves, [float("inf"), 120_000, 110_000], 100_000) == "80% (100%/90%/50%)"  # finished: all it will


def test_the_tasks_after_door_run_arms_that_exist_with_the_recipe_that_opened_it():
    from bench.bench_robosuite import (
        ARMS,
        ARMS_AFTER_DOOR,
        BACK_TO_DOOR,
        MADE_AFTER_DOOR,
        RECIPE,
        TASK_ARMS,
        TASKS,
        Scale,
    )

    known = {a.key: a for a in ARMS}
    assert set(ARMS_AFTER_DOOR) == set(TASKS) - {"Door"} and set(TASK_ARMS) == set(TASKS)
    for task, keys in TASK_ARMS.items():
        assert set(keys) <= set(known), task  # a misspelt key would drop its arm without a word
        ran = {a.key for a in ARMS if Scale().seeds_of(task, a)}
        assert ran == set(keys) and RECIPE in ran, task
    # Door runs every arm but those made for the tasks after it (bar those brought back to it),
    # each of which one of them runs
    door = set(known) - set(MADE_AFTER_DOOR) | set(BACK_TO_DOOR)
    assert {a.key for a in ARMS if Scale().seeds_of("Door", a)} == door
    assert set(BACK_TO_DOOR) <= set(MADE_AFTER_DOOR)
    assert all(any(key in keys for keys in ARMS_AFTER_DOOR.values()) for key in MADE_AFTER_DOOR)


def test_an_arm_with_demos_samples_the_demos_its_encoder_is_fitted_on(tmp_path, monkeypatch):
    import bench.bench_robosuite as bench
    from tdrp_cli.rl.config import TrainConfig

    scale = bench.Scale.smoke()
    recorded = tmp_path / "Wipe-expert.mcap"  # where the cache keeps the task's demos (not collected here)
    monkeypatch.setattr(
        bench, "demos_of", lambda root, task, s: recorded if (root, task, s) == (tmp_path, "Wipe", scale) else None
    )
    for arm in bench.ARMS:
        config = bench.run_config("Wipe", arm, 0, scale, tmp_path)
        assert config.get("demos") == ((recorded,) if arm.demos else None), arm.key
    with_demos = next(a for a in bench.ARMS if a.demos)
    config = TrainConfig(run_dir=tmp_path / "run", **bench.run_config("Wipe", with_demos, 0, scale, tmp_path))
    assert config.to_dict()["demos"] == [str(recorded)] and config.sampled_demo_ratio == 0.5


def test_a_stall_line_judges_failures_by_where_they_stop_and_successes_at_the_success():
    import numpy as np

    from bench.bench_robosuite import stall_summary
    from bench.lib.stalls import Stall

    fast = np.r_[np.full(36, 16.0), [12.0, 8.0, 5.0, 3.0]]  # opens the door in 40 steps: a flat last half
    stuck = np.r_[np.linspace(10.0, 4.0, 50), np.full(50, 4.0)]
    off = [np.full(40, 1.5), np.full(100, 0.5)]
    assert stall_summary(Stall("p", [fast], [off[0]], [True])) == (
        "1 of 1 succeed; at a success it is 19% of the start's, the episodes' last halves 1.50 from the nearest "
        "demo state"
    )
    assert stall_summary(Stall("p", [stuck], [off[1]], [False])) == (
        "0 of 1 succeed; the learned distance ends at 40% of the start's, 0.50 from the nearest demo state"
    )
    both = stall_summary(Stall("p", [fast, stuck], off, [True, False]))
    assert both == (
        "1 of 2 succeed; the failures' learned distance ends at 40% of the start's, 0.50 from the nearest demo "
        "state; at a success it is 19% of the start's"
    )
    # judged beside the demos' own distance to each other, under the same encoder, where the stall has it
    assert stall_summary(Stall("p", [stuck], [off[1]], [False], demos_off=0.3)) == (
        "0 of 1 succeed; the learned distance ends at 40% of the start's, 0.50 from the nearest demo state "
        "(the demos' own: 0.30)"
    )


def test_a_stall_line_says_how_episodes_ended_and_the_tasks_progress(tiny_dataset):
    from dataclasses import replace

    import numpy as np

    from bench.bench_robosuite import stall_summary
    from bench.lib.stalls import Stall, TaskProgress, episode_ends, episode_progress
    from tdrp_cli.data.reader import load_dataset

    short, long = np.linspace(10.0, 9.0, 8), np.full(500, 9.0)
    off = [np.full(8, 1.0), np.full(500, 2.0)]
    ended = Stall(
        "p", [short, short, long], [off[0], off[0], off[1]], [False] * 3, None, ["failure"] * 2 + ["time limit"]
    )
    wiped = replace(ended, progress=[0.0, 0.1, 0.5])
    assert stall_summary(ended).endswith(
        "; 2 ended at a failure (median 8 steps), 1 by the time limit (median 500 steps)"
    )
    said = stall_summary(wiped, TaskProgress("object-state[0]", "of the markers wiped"))
    assert said.endswith("(median 500 steps); 10% of the markers wiped (median at the episodes' ends)")
    assert stall_summary(replace(wiped, ends=None)) == stall_summary(
        Stall("p", wiped.distance, wiped.off_demos, wiped.success)
    )
    round_trip = Stall.from_record(wiped.to_record())
    assert (round_trip.ends, round_trip.progress) == (wiped.ends, wiped.progress)
    # read off recorded episodes: the maze's expert ends each at a success; progress is the column's final value
    data = load_dataset(tiny_dataset)
    assert episode_ends(data) == ["success"] * data.num_episodes
    name = data.meta.obs_names[1]
    assert episode_progress(data, TaskProgress(name, "")) == [float(x) for x in data.final_obs[:, 1]]


def test_an_arm_that_sets_the_start_shaping_rescales_lambda_alone(shaping_models, tiny_dataset):
    from dataclasses import replace

    import numpy as np

    from bench.bench_robosuite import ARMS, arm_variant, model_key
    from tdrp_cli.data.reader import load_dataset
    from tdrp_cli.goals import GoalSet
    from tdrp_cli.reward.model import RewardModel

    model = RewardModel.load(shaping_models / "reward.pt")
    start = GoalSet.load(shaping_models / "goals.pt").start_distance
    demos = load_dataset(tiny_dataset)
    (steep,) = [a for a in ARMS if a.start_shaping is not None]
    plain = replace(steep, start_shaping=None)
    assert model_key(steep) != model_key(plain)  # two reward models, not one under two arms
    steeper, as_task = arm_variant(model, start, demos, steep), arm_variant(model, start, demos, plain)
    assert steeper.lam * start == pytest.approx(steep.start_shaping) and as_task.lam == model.lam
    assert steeper.support is not None and as_task.support is not None  # both guarded, as the arm asks
    obs = demos.obs[::7]
    np.testing.assert_allclose(steeper.distance(obs), as_task.distance(obs))  # the same distance, the same guard


def test_the_potential_arm_shapes_by_the_same_distance_without_paying_for_an_early_end(shaping_models, tiny_dataset):
    from dataclasses import replace

    import numpy as np

    from bench.bench_robosuite import ARMS, ARMS_AFTER_DOOR, arm_variant, model_key
    from tdrp_cli.data.reader import load_dataset
    from tdrp_cli.goals import GoalSet
    from tdrp_cli.reward.model import RewardModel

    model = RewardModel.load(shaping_models / "reward.pt")
    start = GoalSet.load(shaping_models / "goals.pt").start_distance
    demos = load_dataset(tiny_dataset)
    (potential,) = [a for a in ARMS if a.form == "potential"]
    assert potential.key in ARMS_AFTER_DOOR["Wipe"]  # the task that ends episodes at a failure
    paper = replace(potential, form="paper")
    assert model_key(potential) != model_key(paper)
    as_potential, as_paper = arm_variant(model, start, demos, potential), arm_variant(model, start, demos, paper)
    assert (as_potential.form, as_paper.form) == ("potential", "paper") and as_potential.lam == as_paper.lam
    obs = demos.obs[:40]
    distance = as_paper.distance(obs)
    np.testing.assert_allclose(as_potential.distance(obs), distance)
    # discounted over an episode, the paper's form charges every step, so the sooner an episode
    # ends the less it is charged; the potential form's sum is lambda * (d(s_0) - gamma^T d(s_T)):
    # only where an episode ends counts, not how soon
    gamma, lam = as_potential.gamma, as_potential.lam
    raw = np.zeros(len(obs) - 1)

    def discounted(reward, end):
        shaped = reward.shape(raw[:end], distance[:end], distance[1 : end + 1])
        return float(np.sum(shaped * gamma ** np.arange(end)))

    assert discounted(as_paper, 1) > discounted(as_paper, len(raw))
    for end in (1, 10, len(raw)):
        assert discounted(as_potential, end) == pytest.approx(lam * (distance[0] - gamma**end * distance[end]))


def test_the_absorbing_arm_charges_a_failure_as_standing_where_it_ended(shaping_models, tiny_dataset):
    from dataclasses import replace

    import numpy as np

    from bench.bench_robosuite import ARMS, ARMS_AFTER_DOOR, arm_variant, model_key
    from tdrp_cli.data.reader import load_dataset
    from tdrp_cli.goals import GoalSet
    from tdrp_cli.reward.model import RewardModel

    model = RewardModel.load(shaping_models / "reward.pt")
    start = GoalSet.load(shaping_models / "goals.pt").start_distance
    demos = load_dataset(tiny_dataset)
    (absorbing,) = [a for a in ARMS if a.form == "absorbing" and not a.demos]
    assert absorbing.key in ARMS_AFTER_DOOR["Wipe"]
    paper = replace(absorbing, form="paper")
    assert model_key(absorbing) != model_key(paper)
    as_absorbing, as_paper = arm_variant(model, start, demos, absorbing), arm_variant(model, start, demos, paper)
    assert as_absorbing.form == "absorbing" and as_absorbing.lam == as_paper.lam
    obs = demos.obs[:40]
    distance = as_paper.distance(obs)
    np.testing.assert_allclose(as_absorbing.distance(obs), distance)
    gamma, lam = as_absorbing.gamma, as_absorbing.lam
    raw = np.zeros(len(obs) - 1)

    def discounted(reward, end, failed):
        ends = np.zeros(end, bool)
        ends[-1] = failed
        shaped = reward.shape(raw[:end], distance[:end], distance[1 : end + 1], ends)
        return float(np.sum(shaped * gamma ** np.arange(end)))

    for end in (1, 10, len(raw)):
        # ended at a failure: the paper's sum, then its end state's distance charged at every step for ever
        standing = lam * distance[end] * gamma**end / (1 - gamma)
        assert discounted(as_absorbing, end, True) == pytest.approx(discounted(as_paper, end, True) - standing)
        # ended at a success (or by the time limit): the paper's form, unchanged
        assert discounted(as_absorbing, end, False) == pytest.approx(discounted(as_paper, end, False))
    # so an early failure is never cheaper than standing at its end state to the horizon and beyond
    assert discounted(as_absorbing, 1, True) < discounted(as_paper, 1, True)


def test_the_table_reports_each_budgets_end_beside_the_issues_marks():
    from bench.bench_robosuite import Scale, report_marks

    assert report_marks(Scale().steps_of("Door")) == [100_000, 200_000, 300_000]
    assert report_marks(Scale().steps_of("Wipe")) == [100_000, 150_000]  # the smaller tasks' budget: its end too
    assert report_marks(Scale.smoke().steps) == [300]
