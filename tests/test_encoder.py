"""The TDRP encoder: the banded loss against a plain Eq. 2, training, the file, the commands."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import SHIPPED, run_tdrp
from PIL import Image
from reference_loss import reference_loss

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder.episodes import Windows
from tdrp_cli.encoder.fit import EpisodeStates, FitConfig, fit_encoder
from tdrp_cli.encoder.io import load_encoder
from tdrp_cli.encoder.model import Encoder, EncoderConfig
from tdrp_cli.encoder.objectives.tdrp import mean_loss
from tdrp_cli.encoder.quality import raw_view
from tdrp_cli.goals import goal_distance
from tdrp_cli.reward.inference import FrozenDistance


def random_episodes(rng, sizes, obs_dim=5):
    states = [rng.standard_normal((n, obs_dim)).astype(np.float32) * 0.3 for n in sizes]
    flat = np.concatenate(states)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    return states, EpisodeStates(flat, starts, np.array(sizes, np.int64), np.arange(len(sizes)))


@pytest.mark.parametrize(
    "sizes,step,anchors",
    [
        ([40, 17, 63, 2, 9], 5, 8),  # uneven lengths, some shorter than 2*step and than step
        ([30, 30], 10, 4),
        ([12, 3, 25], 6, 40),  # windows longer than every episode
        ([7], 20, 3),  # one episode shorter than step
    ],
)
def test_banded_loss_equals_plain_eq2_with_gradients(sizes, step, anchors):
    rng = np.random.default_rng(sum(sizes))
    states, packed = random_episodes(rng, sizes)
    torch.manual_seed(0)
    encoder = Encoder(EncoderConfig(5, dim=4, hidden=(16,)))
    banded = mean_loss(encoder, packed, step, anchors, windows_per_batch=3)
    banded.backward()
    banded_grads = [p.grad.clone() for p in encoder.parameters()]
    encoder.zero_grad()
    plain = reference_loss(encoder, [torch.from_numpy(s) for s in states], step)
    plain.backward()
    assert torch.allclose(banded, plain, rtol=1e-5, atol=1e-6)
    for a, b in zip(banded_grads, [p.grad for p in encoder.parameters()], strict=True):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)
    assert plain.item() > 0  # both the pull and the hinge terms were exercised


def test_same_seed_same_weights_and_training_lowers_the_loss():
    data = load_dataset(SHIPPED).subset(np.arange(40))
    config = FitConfig(method="tdrp", step=10, dim=8, hidden=(32, 32), epochs=3, seed=5)
    first, second = fit_encoder(data, config), fit_encoder(data, config)
    for key, value in first.encoder.state_dict().items():
        assert torch.equal(value, second.encoder.state_dict()[key]), key
    assert first.history[-1].train_loss < first.history[0].train_loss
    other = fit_encoder(data, FitConfig(method="tdrp", step=10, dim=8, hidden=(32, 32), epochs=3, seed=6))
    assert not torch.equal(other.encoder.net[0].weight, first.encoder.net[0].weight)
    assert len(first.val_episodes) == 4 and not set(first.val_episodes) & set(first.train_episodes)


def test_packed_episodes_carry_the_actions_row_for_row(tiny_dataset):
    data = load_dataset(tiny_dataset)
    episodes = np.array([4, 1, 2])
    packed = EpisodeStates.from_dataset(data, episodes)
    assert packed.actions.dtype == np.float32 and packed.actions.shape == (len(packed.states), data.actions.shape[1])
    for i, e in enumerate(episodes.tolist()):
        steps = slice(int(packed.starts[i]), int(packed.starts[i] + packed.sizes[i]) - 1)
        assert np.array_equal(packed.states[steps], data.obs[data.episode_slice(e)])
        assert np.array_equal(packed.actions[steps], data.actions[data.episode_slice(e)])  # a_t beside s_t
    last = packed.starts + packed.sizes - 1  # s_T took no action: zeros, and no transition starts there
    assert not packed.actions[last].any() and not np.isin(last, packed.transition_starts()).any()
    assert EpisodeStates(packed.states, packed.starts, packed.sizes, packed.source).actions is None


@pytest.fixture(scope="module")
def encoder_file(tmp_path_factory, tiny_dataset):
    out = tmp_path_factory.mktemp("enc") / "enc.pt"
    result = run_tdrp(
        "fit-encoder",
        tiny_dataset,
        "-o",
        out,
        "--method",
        "tdrp",
        "--step",
        "10",
        "--epochs",
        "2",
        "--hidden",
        "32,32",
        "--dim",
        "8",
        "--val-frac",
        "0.34",
        "--json",
    )
    assert result.code == 0, result.stderr
    metrics = result.json()
    assert metrics["epochs"] == 2 and metrics["val_loss"] > 0 and -1 <= metrics["val_encoder_pairs_spearman"] <= 1
    assert "fit-encoder" in result.stderr
    return out


def test_encoder_file_is_weights_only_and_self_describing(encoder_file, tiny_dataset):
    payload = torch.load(encoder_file, weights_only=True)
    assert payload["format"] == "tdrp.encoder" and payload["version"] == 1 and payload["method"] == "tdrp"
    assert payload["train"]["step"] == 10 and payload["config"]["hidden"] == [32, 32]
    assert payload["data"]["env_spec"] == "maze:umaze?start=random&distractors=2"
    assert payload["data"]["obs_names"][-1] == "distractor[1]"
    model, header = load_encoder(encoder_file)
    data = load_dataset(tiny_dataset)
    z = model.encode(data.obs)
    assert z.shape == (data.num_steps, 8) and np.isfinite(z).all()
    train = np.concatenate([data.episode_states(e) for e in header["data"]["train_episodes"]])
    assert torch.allclose(model.obs_mean, torch.as_tensor(train.mean(0)), atol=1e-5)  # from the training episodes


def test_eval_encoder_with_ground_truth(encoder_file, tiny_dataset):
    result = run_tdrp("eval-encoder", encoder_file, tiny_dataset, "--env", "maze:umaze", "--json")
    assert result.code == 0, result.stderr
    report = result.json()
    keys = ("pairs_spearman", "final_spearman", "truth_spearman_still", "truth_spearman_moving", "truth_spearman_goal")
    for key in (*keys, "descent", "goal_set_descent"):
        assert -1 <= report[f"encoder_{key}"] <= 1 and -1 <= report[f"raw_{key}"] <= 1, key
    assert report["true_descent"] == 1.0 and 0 < report["xy_descent"] < 1
    text = run_tdrp("eval-encoder", encoder_file, tiny_dataset)  # the data records its maze: ground truth too
    assert text.code == 0 and "Spearman" in text.stdout and "ground truth" in text.stdout


def test_viz_writes_real_pngs(encoder_file, tiny_dataset, tmp_path):
    out = tmp_path / "emb.png"
    result = run_tdrp("viz", encoder_file, encoder_file, tiny_dataset, "-o", out, "--episodes", "4")
    assert result.code == 0, result.stderr
    with Image.open(out) as image:
        assert image.format == "PNG" and image.width > 800
    land = tmp_path / "land.png"
    twin = tmp_path / "twin.pt"  # the same method and step: each keeps its own panel and figures
    twin.write_bytes(encoder_file.read_bytes())
    result = run_tdrp("viz", "--landscape", encoder_file, twin, tiny_dataset, "--env", "maze:umaze", "-o", land)
    assert result.code == 0, result.stderr
    figures = result.json()["figures"]
    assert figures["true shortest path"]["descent"] == 1.0
    mine = [key for key in figures if key.endswith((f"({encoder_file.name})", "(twin.pt)"))]
    assert len(mine) == 2 and figures[mine[0]] == figures[mine[1]]
    with Image.open(land) as image:
        assert image.format == "PNG" and image.width > 1500


def test_fit_encoder_under_torchrun(tiny_dataset, tmp_path):
    out = tmp_path / "ddp.pt"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node=2",
        "--master_port=29541",
        "-m",
        "tdrp_cli",
        "fit-encoder",
        str(tiny_dataset),
        "-o",
        str(out),
        "--step",
        "5",
        "--epochs",
        "2",
        "--hidden",
        "16",
        "--dim",
        "4",
        "--json",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count('"output"') == 1  # rank 0 alone prints and writes
    _, header = load_encoder(out)
    assert header["metrics"]["ranks"] == 2


@pytest.mark.parametrize(
    "content,problem",
    [
        (None, "no such file"),
        (b"", "empty file"),
        (b"garbage" * 10, "not a tdrp encoder file"),
    ],
)
def test_bad_encoder_files(tmp_path, tiny_dataset, content, problem):
    path = tmp_path / "enc.pt"
    if content is not None:
        path.write_bytes(content)
    result = run_tdrp("eval-encoder", path, tiny_dataset)
    assert result.code == 2 and problem in result.error_line() and "enc.pt" in result.error_line()


def test_foreign_torch_files_are_refused(tmp_path, tiny_dataset, encoder_file):
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    result = run_tdrp("eval-encoder", other, tiny_dataset)
    assert result.code == 2 and "no format header" in result.error_line()
    future = tmp_path / "future.pt"
    payload = torch.load(encoder_file, weights_only=True)
    torch.save({**payload, "version": 99}, future)
    result = run_tdrp("eval-encoder", future, tiny_dataset)
    assert result.code == 2 and "version 99" in result.error_line()
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": "tdrp.encoder", "evil": object()}, pickled)
    result = run_tdrp("eval-encoder", pickled, tiny_dataset)
    assert result.code == 2 and "not a tdrp encoder file" in result.error_line()


@pytest.mark.parametrize(
    "args,problem",
    [
        (["--step", "0"], "--step must be >= 1"),
        (["--hidden", "256,x"], "--hidden"),
        (["--val-frac", "1.5"], "--val-frac"),
        (["--epochs", "0"], "--epochs"),
        (["--method", "hilbert"], "--method must be one of tdrp, qrl, vae, contrastive, identity"),
    ],
)
def test_bad_fit_options(tmp_path, tiny_dataset, args, problem):
    result = run_tdrp("fit-encoder", tiny_dataset, "-o", tmp_path / "e.pt", *args)
    assert result.code == 2 and problem in result.error_line()
    assert not (tmp_path / "e.pt").exists()


def test_fit_encoder_never_overwrites(tmp_path, tiny_dataset, encoder_file):
    before = encoder_file.read_bytes()
    result = run_tdrp("fit-encoder", tiny_dataset, "-o", encoder_file, "--epochs", "1")
    assert result.code == 2 and "already exists" in result.error_line() and encoder_file.read_bytes() == before


def test_eval_needs_a_maze_for_ground_truth(encoder_file, tiny_dataset):
    result = run_tdrp("eval-encoder", encoder_file, tiny_dataset, "--env", "gym:CartPole-v1")
    assert result.code == 2 and "need a maze" in result.error_line()


@pytest.mark.parametrize("trim", [False, True])
def test_windows_stay_inside_episodes_and_a_short_episode_gives_one_padded(trim):
    sizes = np.array([3, 16, 20], np.int64)
    starts = np.array([0, 3, 19], np.int64)
    data = EpisodeStates(np.zeros((int(sizes.sum()), 2), np.float32), starts, sizes, np.arange(3))
    windows = Windows(data, 16, trim=trim)
    assert len(windows) == 1 + 1 + 5  # the short episode once, whole; then every start that fits
    rows, valid = windows.rows(torch.arange(len(windows)))
    assert rows.shape == (7, 16) and valid[0].sum() == 3 and valid[1:].all()
    assert rows[0, :3].tolist() == [0, 1, 2] and (rows[0, 3:] == 0).all()  # padding repeats the first state
    assert rows[1].tolist() == list(range(3, 19)) and rows[-1, -1] == 38
    episode = np.searchsorted(starts, rows.numpy(), side="right") - 1
    assert (episode == episode[:, :1]).all()  # no window crosses an episode's end
    short, valid = windows.rows(torch.tensor([0]))
    assert short.shape == ((1, 3) if trim else (1, 16)) and valid.all() == trim


def test_ignored_columns_leave_phi_blind_to_them(tiny_dataset, tmp_path):
    """The maze's goal is drawn once per episode: with --ignore-episode-constants phi, its file, its
    reward model's numpy forward pass and its raw view all ignore it; --ignore-columns names more;
    without either nothing is recorded."""
    ignoring = tmp_path / "ignoring.pt"
    fit = ["fit-encoder", tiny_dataset, "--epochs", "1", "--hidden", "32", "--dim", "8", "--json"]
    result = run_tdrp(*fit, "-o", ignoring, "--ignore-episode-constants")
    assert result.code == 0, result.stderr
    assert result.json()["ignored_columns"] == ["desired_goal[0]", "desired_goal[1]"]  # not the distractors
    encoder, payload = load_encoder(ignoring)
    names = load_dataset(tiny_dataset).meta.obs_names
    goal = [names.index("desired_goal[0]"), names.index("desired_goal[1]")]
    assert list(encoder.config.ignored) == goal and payload["config"]["ignored"] == goal
    obs = load_dataset(tiny_dataset).obs[:50]
    moved = obs.copy()
    moved[:, goal] += 0.7
    assert np.array_equal(encoder.encode(obs), encoder.encode(moved))
    other = obs.copy()
    other[:, names.index("observation[0]")] += 0.7
    assert not np.allclose(encoder.encode(obs), encoder.encode(other))
    centres = torch.from_numpy(encoder.encode(obs[:3]))
    frozen = FrozenDistance(encoder, centres)
    assert np.allclose(frozen(moved), frozen(obs), atol=1e-5)
    # the numpy pass expands ||h - c||^2, so at the centres themselves (d = 0) it keeps only about
    # sqrt(float32 eps) * |h|: a few 1e-4 here
    assert np.allclose(frozen(moved), goal_distance(encoder.encode(moved), centres.numpy()), atol=1e-3)
    raw = raw_view(encoder).encode(moved)
    assert (raw[:, goal] == 0).all() and (raw[:, [i for i in range(len(names)) if i not in goal]] != 0).any()
    plain = tmp_path / "plain.pt"
    assert run_tdrp(*fit, "-o", plain).code == 0
    recorded = torch.load(plain, weights_only=True)
    assert "ignored" not in recorded["config"] and "ignore_episode_constants" not in recorded["train"]
    assert load_encoder(plain)[0].config.ignored == ()
    velocity = tmp_path / "velocity.pt"
    named = run_tdrp(*fit, "-o", velocity, "--ignore-columns", "observation[2], observation[3]")
    assert named.code == 0 and named.json()["ignored_columns"] == ["observation[2]", "observation[3]"]
    unknown = run_tdrp(*fit, "-o", tmp_path / "unknown.pt", "--ignore-columns", "observation[2],speed")
    assert unknown.code == 2 and "--ignore-columns: speed not among" in unknown.error_line()
    assert not (tmp_path / "unknown.pt").exists()
    # a pattern: `*` any characters, `?` one, brackets literal (robosuite: `robot0_proprio-state*`)
    pattern = run_tdrp(*fit, "-o", tmp_path / "pattern.pt", "--ignore-columns", "desired_goal*,observation[?]")
    assert pattern.code == 0, pattern.stderr
    ignored = [*(f"observation[{i}]" for i in range(4)), "desired_goal[0]", "desired_goal[1]"]
    assert pattern.json()["ignored_columns"] == [n for n in names if n in ignored]
    nothing = run_tdrp(*fit, "-o", tmp_path / "nothing.pt", "--ignore-columns", "robot?_proprio-state*")
    assert nothing.code == 2 and "--ignore-columns: robot?_proprio-state* not among" in nothing.error_line()
    for bad, problem in (([99], "must be some, not all"), (["x"], "not a list of column indices")):
        broken = tmp_path / f"broken-{bad[0]}.pt"
        torch.save({**payload, "config": {**payload["config"], "ignored": bad}}, broken)
        result = run_tdrp("eval-encoder", broken, tiny_dataset)
        assert result.code == 2 and str(broken) in result.error_line() and problem in result.error_line(), result.stderr


def test_an_encoder_that_ignores_nothing_computes_as_before_the_mask():
    """The column mask must not move a bit where it masks nothing: goal centres, reward models and
    every cache keyed by them depend on phi's exact floats (s / std and s * (1 / std) differ in the
    last bit, which changed the key of a robosuite run of hours)."""
    generator = torch.Generator().manual_seed(0)
    encoder = Encoder(EncoderConfig(obs_dim=6, dim=4, hidden=(16,)))
    obs = torch.randn(200, 6, generator=generator) * 3 + 1
    encoder.set_normaliser(obs.mean(0).numpy(), obs.std(0).numpy())
    assert torch.equal(encoder.normalise(obs), (obs - encoder.obs_mean) / encoder.obs_std)
    folded = FrozenDistance(encoder, torch.zeros(1, 4)).layers[0][0]
    with torch.no_grad():
        expected = (encoder.net[0].weight.double() / encoder.obs_std.double()).T.float().numpy()
    assert np.array_equal(folded, expected)
    masked = Encoder(EncoderConfig(obs_dim=6, dim=4, hidden=(16,), ignored=(2,)))
    masked.load_state_dict(encoder.state_dict())
    kept = [0, 1, 3, 4, 5]
    assert torch.equal(masked.normalise(obs)[:, kept], encoder.normalise(obs)[:, kept])
    assert not masked.normalise(obs)[:, 2].any()
