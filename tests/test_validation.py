"""Nothing silently wrong with non-finite or inconsistent inputs: NaN or inf in the data, a fit
that diverges, files that do not belong together, a file given twice, a damaged or edited tdrp
file, options that make no sense. Each is exit 2 and one line naming the file and the problem
(or, where the command can go on, one warning line), and nothing already written is lost or left
behind. Every case runs through the real command, as a user meets it."""

from __future__ import annotations

import shutil
import uuid
import warnings
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import run_tdrp

from tdrp_cli.data.reader import iter_episodes, load_dataset
from tdrp_cli.data.writer import EpisodeRecord, TrajectoryWriter
from tdrp_cli.errors import NonFiniteDataError, TdrpWarning


def rewrite(src, dst, edit=None, **meta_changes):
    """A copy of dataset `src` under a new dataset id; `edit(e, arrays)` may change episode e's
    obs, actions, rewards and final_obs in place."""
    data = load_dataset(src)
    meta = replace(data.meta, dataset_id=uuid.uuid4().hex, **meta_changes)
    with TrajectoryWriter(dst, meta) as writer:
        for e in range(data.num_episodes):
            rows = data.episode_slice(e)
            arrays = {
                "obs": data.obs[rows].copy(),
                "actions": data.actions[rows].copy(),
                "rewards": data.rewards[rows].copy(),
                "final_obs": data.final_obs[e].copy(),
            }
            if edit is not None:
                edit(e, arrays)
            writer.write_episode(
                EpisodeRecord(
                    int(data.episode_ids[e]),
                    int(data.episode_seeds[e]),
                    arrays["obs"],
                    arrays["actions"],
                    arrays["rewards"],
                    data.terminated[rows],
                    data.truncated[rows],
                    data.success[rows],
                    arrays["final_obs"],
                )
            )
    return dst


def poison(field: str, episodes=(2,), value=np.nan):
    def edit(e, arrays):
        if e in episodes:
            arrays[field].flat[1 % arrays[field].size] = value

    return edit


def edited(src, dst, edit):
    """A tdrp torch file with one field changed, as a user (or a bug) might."""
    payload = torch.load(src, weights_only=True)
    edit(payload)
    torch.save(payload, dst)
    return dst


def no_leftovers(directory) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith((".tmp", ".active")))


@pytest.fixture(scope="module")
def models(tmp_path_factory, tiny_dataset):
    """A good encoder, goals and reward model, made with the real commands."""
    out = tmp_path_factory.mktemp("models")
    paths = {name: out / f"{name}.pt" for name in ("encoder", "goals", "reward")}
    fit = run_tdrp("fit-encoder", tiny_dataset, "--method", "tdrp", "--epochs", "1", "-o", paths["encoder"])
    assert fit.code == 0, fit.stderr
    assert run_tdrp("goals", paths["encoder"], tiny_dataset, "-o", paths["goals"]).code == 0
    assert run_tdrp("shape", paths["encoder"], paths["goals"], "-o", paths["reward"]).code == 0
    return paths


@pytest.fixture(scope="module")
def nan_data(tmp_path_factory, tiny_dataset):
    """Episode 2 of the tiny dataset with one NaN observation."""
    return rewrite(tiny_dataset, tmp_path_factory.mktemp("nan") / "nan.mcap", poison("obs"))


# 1. NaN or inf in the data


@pytest.mark.parametrize("field", ["obs", "actions", "rewards", "final_obs"])
def test_every_field_is_checked_for_nonfinite_values(tmp_path, tiny_dataset, field):
    path = rewrite(tiny_dataset, tmp_path / "bad.mcap", poison(field, (1, 4), np.inf))
    with pytest.raises(NonFiniteDataError, match=rf"bad.mcap: NaN or inf in the {field}.* of episode 1; 2 of 6"):
        load_dataset(path)
    assert load_dataset(path, nonfinite="keep").num_episodes == 6
    with pytest.warns(TdrpWarning, match="dropped 2 of 6 episodes"):
        kept = load_dataset(path, nonfinite="drop")
    assert kept.episode_ids.tolist() == [0, 2, 3, 5] and np.isfinite(kept.obs).all()


def test_fit_encoder_refuses_nonfinite_data_naming_shard_episode_and_count(tmp_path, tiny_dataset):
    def several(e, arrays):
        if e == 1:
            arrays["obs"][3, 0] = np.nan
            arrays["rewards"][0] = np.inf
        if e == 3:
            arrays["final_obs"][0] = -np.inf
        if e == 4:
            arrays["actions"][0, 0] = np.nan

    bad = rewrite(tiny_dataset, tmp_path / "bad.mcap", several)
    result = run_tdrp("fit-encoder", bad, "--method", "tdrp", "--epochs", "1", "-o", tmp_path / "enc.pt")
    assert result.code == 2
    line = result.error_line()
    assert "bad.mcap: NaN or inf in the obs, rewards, episode return of episode 1; 3 of 6 episodes hold" in line
    assert "--drop-nonfinite" in line
    assert not (tmp_path / "enc.pt").exists() and not no_leftovers(tmp_path)


def test_several_shards_name_the_first_and_count_them_all(tmp_path, tiny_dataset, models, nan_data):
    other = rewrite(tiny_dataset, tmp_path / "other.mcap", poison("rewards", (0, 5)))
    result = run_tdrp("eval-encoder", models["encoder"], nan_data, other)
    assert result.code == 2
    line = result.error_line()
    assert f"{nan_data}: NaN or inf in the obs of episode 2; 3 of 12 episodes in 2 shards hold some" in line


@pytest.mark.parametrize(
    "command",
    [
        ["goals", "{encoder}", "{data}", "-o", "{out}/goals.pt"],
        ["eval-encoder", "{encoder}", "{data}"],
        ["viz", "{encoder}", "{data}", "-o", "{out}/fig.png"],
        ["shape", "--explain", "{reward}", "{data}"],
        ["train", "maze:umaze?distractors=2", "--online", "--online-data", "{data}", "-o", "{out}/run"],
    ],
    ids=lambda c: c[0],
)
def test_every_command_that_reads_data_refuses_nonfinite_values(tmp_path, models, nan_data, command):
    names = {"encoder": models["encoder"], "reward": models["reward"], "data": nan_data, "out": tmp_path}
    result = run_tdrp(*[part.format(**names) for part in command])
    assert result.code == 2
    line = result.error_line()
    assert "nan.mcap: NaN or inf in the obs of episode 2; 1 of 6 episodes holds some" in line
    drops = command[0] in ("goals", "train")  # the commands with --drop-nonfinite say so
    assert ("--drop-nonfinite" in line) == drops
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a run directory


def test_drop_nonfinite_trains_and_clusters_on_the_rest(tmp_path, nan_data):
    encoder = tmp_path / "enc.pt"
    fit = run_tdrp("fit-encoder", nan_data, "--method", "tdrp", "--epochs", "1", "--drop-nonfinite", "-o", encoder)
    assert fit.code == 0, fit.stderr
    assert "tdrp: warning: " in fit.stderr and "dropped 1 of 6 episodes holding NaN or inf" in fit.stderr
    payload = torch.load(encoder, weights_only=True)
    assert payload["data"]["episodes"] == 5
    assert all(torch.isfinite(v).all() for v in payload["state_dict"].values())
    goals = run_tdrp("goals", encoder, nan_data, "--drop-nonfinite", "-o", tmp_path / "goals.pt", "--json")
    assert goals.code == 0 and goals.json()["states"] == 5
    assert "dropped 1 of 6 episodes" in goals.error_line()  # the one line on stderr is the warning


def test_drop_nonfinite_with_nothing_left_is_an_error(tmp_path, tiny_dataset):
    every = rewrite(tiny_dataset, tmp_path / "every.mcap", poison("obs", range(6)))
    result = run_tdrp("fit-encoder", every, "--drop-nonfinite", "-o", tmp_path / "enc.pt")
    assert result.code == 2 and "every.mcap: every episode holds NaN or inf" in result.error_line()
    assert not (tmp_path / "enc.pt").exists()


def test_an_existing_output_survives_refused_data(tmp_path, models, nan_data):
    target = tmp_path / "goals.pt"
    shutil.copy(models["goals"], target)
    before = target.read_bytes()
    result = run_tdrp("goals", models["encoder"], nan_data, "-o", target, "--force")
    assert result.code == 2 and "nan.mcap" in result.error_line()
    assert target.read_bytes() == before and not no_leftovers(tmp_path)


def test_info_counts_nonfinite_episodes_instead_of_refusing(nan_data):
    result = run_tdrp("info", nan_data, "--json")
    assert result.code == 0, result.stderr
    summary = result.json()
    assert summary["episodes"] == 6 and summary["nonfinite_episodes"] == 1
    assert summary["first_nonfinite"] == f"episode 2 of {nan_data}"
    text = run_tdrp("info", nan_data).stdout
    assert "non-finite     1 episode with NaN or inf" in text


def test_streaming_checks_each_episode(tmp_path, tiny_dataset, nan_data):
    seen = []
    with pytest.raises(NonFiniteDataError, match="nan.mcap: NaN or inf in the obs of episode 2"):
        for episode in iter_episodes([nan_data]):
            seen.append(episode.summary.episode)
    assert seen == [0, 1]  # what came before the bad episode was yielded
    with pytest.warns(TdrpWarning, match="dropped 1 episode holding NaN or inf"):
        assert [e.summary.episode for e in iter_episodes([nan_data], nonfinite="drop")] == [0, 1, 3, 4, 5]
    assert len(list(iter_episodes([nan_data], nonfinite="keep"))) == 6


# 2. A fit whose loss or weights become non-finite


def test_weights_that_become_nonfinite_are_never_saved(tmp_path, tiny_dataset):
    out = tmp_path / "enc.pt"
    result = run_tdrp("fit-encoder", tiny_dataset, "--method", "tdrp", "--epochs", "3", "--lr", "1e30", "-o", out)
    assert result.code == 2
    line = result.error_line()
    assert f"{out}: not written: --method tdrp: the " in line and " became non-finite (" in line
    assert list(tmp_path.iterdir()) == []


def test_a_loss_that_becomes_nonfinite_stops_the_fit_at_that_epoch(tmp_path, tiny_dataset):
    out = tmp_path / "enc.pt"
    result = run_tdrp("fit-encoder", tiny_dataset, "--method", "qrl", "--epochs", "3", "--lr", "1e30", "-o", out)
    assert result.code == 2
    line = result.error_line()
    assert f"{out}: not written: --method qrl: the " in line and " loss became non-finite (nan) in epoch 1 of 3" in line
    assert list(tmp_path.iterdir()) == []


# 3. Files read together must match


def test_mismatched_obs_dims_are_one_line_not_a_broadcast_error(tmp_path, tiny_dataset, models):
    eight = tmp_path / "eight.mcap"
    assert run_tdrp("collect", "maze:umaze?start=random", "--episodes", "1", "-o", eight).code == 0
    result = run_tdrp("fit-encoder", tiny_dataset, eight, "-o", tmp_path / "enc.pt")
    assert result.code == 2
    line = result.error_line()
    assert f"{eight}: obs/action dims 8/2, {tiny_dataset} 10/2: files read together must match" in line
    viz = run_tdrp("viz", models["encoder"], eight, "-o", tmp_path / "fig.png")  # an encoder and data that differ
    assert viz.code == 2 and f"{eight}: 8-d observations, {models['encoder']} takes 10" in viz.error_line()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eight.mcap"]


def test_datasets_must_share_env_names_and_layout_but_not_options(tmp_path, tiny_dataset):
    gym = rewrite(tiny_dataset, tmp_path / "gym.mcap", env_spec="gym:PointMaze-v3", maze_rows=None)
    names = rewrite(
        tiny_dataset, tmp_path / "names.mcap", obs_names=["x", *load_dataset(tiny_dataset).meta.obs_names[1:]]
    )
    layout = rewrite(tiny_dataset, tmp_path / "layout.mcap", maze_name="other", maze_rows=["#####", "#S.G#", "#####"])
    fixed = rewrite(tiny_dataset, tmp_path / "fixed.mcap", env_spec="maze:umaze?start=fixed&distractors=2&max_steps=50")
    for odd, problem in [
        (gym, "recorded on gym:PointMaze-v3, {first} on maze:umaze?start=random&distractors=2 (another env"),
        (names, "observation names differ from {first}'s (at 0: 'x', there "),
        (layout, "(another maze layout)"),
    ]:
        result = run_tdrp("info", tiny_dataset, odd)
        assert result.code == 2
        line = result.error_line()
        assert line.startswith(f"tdrp: error: {odd}: ") and problem.format(first=tiny_dataset) in line, line
    same = run_tdrp("info", tiny_dataset, fixed, "--json")  # start=fixed beside start=random: one dataset
    assert same.code == 0 and same.json()["episodes"] == 12, same.stderr


# 4. A file given twice is read once


def test_the_same_file_or_shard_given_twice_is_read_once(tmp_path, tiny_dataset):
    copy = tmp_path / "copy.mcap"
    shutil.copy(tiny_dataset, copy)
    again = tiny_dataset.parent / ".." / tiny_dataset.parent.name / tiny_dataset.name  # the same file, by another path
    result = run_tdrp("info", tiny_dataset, again, copy, "--json")
    assert result.code == 0, result.stderr
    assert result.json()["episodes"] == 6 and result.json()["shards"] == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("tdrp: warning: ") for line in lines)
    assert "given twice; read once" in lines[0]
    assert f"{copy}: the same shard as {tiny_dataset}" in lines[1] and lines[1].endswith("read once")
    fit = run_tdrp("fit-encoder", tiny_dataset, copy, "--method", "identity", "--json", "-o", tmp_path / "e.pt")
    assert fit.code == 0 and f"tdrp: warning: {copy}: the same shard as" in fit.stderr
    assert torch.load(tmp_path / "e.pt", weights_only=True)["data"]["episodes"] == 6


# 5. Every field of every tdrp file is checked on load


def _set(*keys, value):
    def edit(payload):
        for key in keys[:-1]:
            payload = payload[key]
        payload[keys[-1]] = value(payload[keys[-1]]) if callable(value) else value

    return edit


def _nan_at_first(tensor):
    tensor = tensor.clone()
    tensor.view(-1)[0] = float("nan")
    return tensor


def _supported(slope=0.5, tube=0.1):
    """A support of three states, at `slope`, with a tube of radius `tube`."""

    def edit(payload):
        payload["support_states"], payload["support_slope"], payload["support_tube"] = torch.zeros(3, 10), slope, tube

    return edit


REWARD_EDITS = [
    (_set("lambda", value="0.1"), "lambda is '0.1' (type str), not a number"),
    (_set("lambda", value=float("inf")), "lambda is inf, not a finite number"),
    (_set("lambda", value=-1.0), "lambda is -1, must be >= 0"),
    (_set("gamma", value=1.5), "gamma is 1.5, must be in (0, 1]"),
    (_set("form", value="exotic"), "form is 'exotic', expected one of paper, potential"),
    (_set("mode", value=3), "mode is 3 (type int), not a string"),
    (_set("centres", value=lambda c: c[:, :5]), "centres has shape (6, 5), expected (N, 32)"),
    (_set("centres", value=_nan_at_first), "centres has 1 NaN or inf value"),
    (_set("goal_states", value=_nan_at_first), "goal_states has 1 NaN or inf value"),
    (_set("support_states", value=torch.zeros(3, 4)), "support_states has shape (3, 4), expected (N, 10)"),
    (_set("support_states", value=torch.full((3, 10), float("nan"))), "support_states has 30 NaN or inf values"),
    (_supported(slope=-0.5), "support_slope is -0.5, must be >= 0"),
    (_supported(slope="steep"), "support_slope is 'steep' (type str), not a number"),
    (_supported(tube=float("nan")), "support_tube is nan, not a finite number"),
    (_set("encoder", "state_dict", "net.0.weight", value=_nan_at_first), "encoder.state_dict.net.0.weight has 1 NaN"),
    (_set("encoder", "config", "hidden", value="256"), "encoder.config.hidden is '256', not a list of integers"),
]


@pytest.mark.parametrize("edit,problem", REWARD_EDITS)
def test_bad_reward_model_fields(tmp_path, models, tiny_dataset, edit, problem):
    bad = edited(models["reward"], tmp_path / "bad.pt", edit)
    result = run_tdrp("shape", "--explain", bad, tiny_dataset)
    assert result.code == 2
    assert f"{bad}: malformed reward model: {problem}" in result.error_line()


def test_train_refuses_a_bad_reward_model_before_making_its_run(tmp_path, models):
    bad = edited(models["reward"], tmp_path / "bad.pt", _set("lambda", value=float("inf")))
    result = run_tdrp("train", "maze:umaze?distractors=2", "--reward-model", bad, "-o", tmp_path / "run")
    assert result.code == 2 and "bad.pt: malformed reward model: lambda is inf" in result.error_line()
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "edit,problem",
    [
        (_set("state_dict", "net.2.bias", value=_nan_at_first), "state_dict.net.2.bias has 1 NaN or inf value"),
        (_set("state_dict", "obs_std", value=torch.zeros_like), "state_dict.obs_std holds values <= 0"),
        (_set("config", "obs_dim", value=10.0), "config.obs_dim is 10.0 (type float), not an integer"),
        (_set("train", value=[25]), "train is [25] (type list), not a mapping"),
    ],
)
def test_bad_encoder_fields(tmp_path, models, tiny_dataset, edit, problem):
    bad = edited(models["encoder"], tmp_path / "bad.pt", edit)
    result = run_tdrp("goals", bad, tiny_dataset, "-o", tmp_path / "goals.pt")
    assert result.code == 2
    assert f"{bad}: malformed encoder file: {problem}" in result.error_line()
    assert not (tmp_path / "goals.pt").exists()


@pytest.mark.parametrize(
    "edit,problem",
    [
        (_set("start_distance", value=float("nan")), "malformed goals file: start_distance is nan, not a finite"),
        (_set("centres", value=lambda c: c.long()), "malformed goals file: centres is a torch.int64 tensor"),
        (_set("source", value="middle"), "malformed goals file: source is 'middle', expected one of final, initial"),
        (_set("centres", value=lambda c: c[:, :3]), "3-d centres, but"),  # fingerprint intact, width wrong
    ],
)
def test_bad_goals_fields(tmp_path, models, edit, problem):
    bad = edited(models["goals"], tmp_path / "bad.pt", edit)
    result = run_tdrp("shape", models["encoder"], bad, "-o", tmp_path / "reward.pt")
    assert result.code == 2
    assert f"{bad}: {problem}" in result.error_line()
    assert not (tmp_path / "reward.pt").exists()


# 6. Options that make no sense


@pytest.mark.parametrize(
    "args,problem",
    [
        (["shape", "{encoder}", "{goals}", "--lambda", "inf", "-o", "{out}/r.pt"], "--lambda must be >= 0 and finite"),
        (["shape", "{encoder}", "{goals}", "--lambda", "nan", "-o", "{out}/r.pt"], "--lambda must be >= 0 and finite"),
        (["shape", "{encoder}", "{goals}", "--lambda", "-1", "-o", "{out}/r.pt"], "--lambda must be >= 0 and finite"),
        (
            ["shape", "{encoder}", "{goals}", "--support-slope", "1", "-o", "{out}/r.pt"],
            "--support-slope needs --support",
        ),
        (
            ["shape", "{encoder}", "{goals}", "--support", "{data}", "--support-slope", "-1", "-o", "{out}/r.pt"],
            "--support-slope must be >= 0 and finite",
        ),
        (["shape", "--explain", "{reward}", "{data}", "--episodes", "-2"], "--episodes must be >= 1, got -2"),
        (["goals", "{encoder}", "{data}", "--clusters", "0", "-o", "{out}/g.pt"], "--clusters must be >= 1"),
        (["viz", "{encoder}", "{data}", "--episodes", "0", "-o", "{out}/f.png"], "--episodes must be >= 1"),
        (["fit-encoder", "{data}", "--lr", "inf", "-o", "{out}/e.pt"], "--lr must be a finite number"),
        (["train", "maze:umaze", "--clip-range", "-1", "-o", "{out}/run"], "--clip-range must be > 0"),
        (["train", "maze:umaze", "--lr", "inf", "-o", "{out}/run"], "--lr must be a finite number, got inf"),
        (["train", "maze:umaze", "--num-envs", "100000", "-o", "{out}/run"], "--num-envs must be in 1..256"),
        (["collect", "maze:umaze?distractors=100000000", "-o", "{out}/x.mcap"], "distractors=100000000 in maze"),
        (["collect", "maze:umaze?max_steps=1000000000", "-o", "{out}/x.mcap"], "must be in 1..100000"),
        (["collect", "maze:umaze", "--max-steps", "1000000000", "-o", "{out}/x.mcap"], "--max-steps must be in"),
        (["collect", "maze:umaze", "--num-envs", "100000", "-o", "{out}/x"], "--num-envs must be in 1..256"),
    ],
)
def test_options_that_make_no_sense_are_refused(tmp_path, models, tiny_dataset, args, problem):
    names = {**models, "data": tiny_dataset, "out": tmp_path}
    result = run_tdrp(*[a.format(**names) for a in args])
    assert result.code == 2
    assert problem in result.error_line()
    assert list(tmp_path.iterdir()) == []


def test_library_warnings_are_ordinary_python_warnings(tiny_dataset):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_dataset([tiny_dataset, tiny_dataset])
    assert [w.category for w in caught] == [TdrpWarning]
