"""The MCAP trajectory format: exact roundtrip, fast decode == protobuf decode, fallback path."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from tdrp_cli.data.reader import iter_episodes, load_dataset
from tdrp_cli.data.schema import (
    EPISODE_TOPIC,
    EPISODE_TYPE,
    METADATA_NAME,
    STEP_TOPIC,
    STEP_TYPE,
    DatasetMeta,
    StepLayout,
    message_classes,
    schema_data,
)
from tdrp_cli.data.writer import EpisodeRecord, TrajectoryWriter


def make_meta(obs_dim: int, action_dim: int) -> DatasetMeta:
    return DatasetMeta(
        "maze:medium",
        obs_dim,
        action_dim,
        [f"o{i}" for i in range(obs_dim)],
        [f"a{i}" for i in range(action_dim)],
        0.01,
        "random",
        0,
        uuid.uuid4().hex,
    )


def random_episodes(rng, count: int, obs_dim: int, action_dim: int) -> list[EpisodeRecord]:
    episodes = []
    for e in range(count):
        n = int(rng.integers(1, 400))
        term = np.zeros(n, bool)
        term[-1] = rng.random() < 0.5
        episodes.append(
            EpisodeRecord(
                episode=e * 7 + 2**40,
                seed=int(rng.integers(2**32)),
                obs=rng.standard_normal((n, obs_dim)).astype(np.float32),
                actions=rng.uniform(-1, 1, (n, action_dim)).astype(np.float32),
                rewards=(rng.random(n) < 0.1).astype(np.float32) * rng.standard_normal(n).astype(np.float32),
                terminated=term,
                truncated=~term & (np.arange(n) == n - 1),
                success=rng.random(n) < 0.2,
                final_obs=rng.standard_normal(obs_dim).astype(np.float32),
            )
        )
    return episodes


def write(path, episodes, obs_dim, action_dim):
    with TrajectoryWriter(path, make_meta(obs_dim, action_dim)) as writer:
        for ep in episodes:
            writer.write_episode(ep)
    return path


@pytest.mark.parametrize("obs_dim,action_dim", [(8, 2), (64, 7), (1, 1), (200, 12)])
def test_roundtrip_is_exact(tmp_path, obs_dim, action_dim):
    episodes = random_episodes(np.random.default_rng(obs_dim), 9, obs_dim, action_dim)
    data = load_dataset(write(tmp_path / "d.mcap", episodes, obs_dim, action_dim))
    assert data.num_episodes == 9 and data.num_steps == sum(e.length for e in episodes)
    for name, field in [
        ("obs", "obs"),
        ("actions", "actions"),
        ("rewards", "rewards"),
        ("terminated", "terminated"),
        ("truncated", "truncated"),
        ("success", "success"),
    ]:
        assert np.array_equal(getattr(data, name), np.concatenate([getattr(e, field) for e in episodes])), name
    assert np.array_equal(data.final_obs, np.stack([e.final_obs for e in episodes]))
    assert data.episode_ids.tolist() == [e.episode for e in episodes]
    assert data.episode_seeds.tolist() == [e.seed for e in episodes]
    assert data.episode_success.tolist() == [bool(e.success.any()) for e in episodes]
    assert np.allclose(data.episode_returns, [e.episode_return for e in episodes])
    assert data.obs.flags.c_contiguous and data.obs.dtype == np.float32
    e = 4
    assert np.array_equal(data.episode_states(e), np.concatenate([episodes[e].obs, episodes[e].final_obs[None]]))
    streamed = list(iter_episodes([tmp_path / "d.mcap"]))
    assert [s.summary.episode for s in streamed] == [e.episode for e in episodes]
    assert all(
        np.array_equal(s.obs, e.obs) and np.array_equal(s.actions, e.actions)
        for s, e in zip(streamed, episodes, strict=True)
    )


def test_layout_varint_lengths():
    assert StepLayout(31, 1).template[StepLayout(31, 1).dtype.fields["obs"][1] - 1] == 124  # one byte < 128
    layout = StepLayout(64, 7)  # 256 bytes of obs need a two-byte length
    obs_at = layout.dtype.fields["obs"][1]
    assert list(layout.template[obs_at - 3 : obs_at]) == [0x1A, 0x80, 0x02]


def test_fast_decode_equals_protobuf_decode_of_every_message(tmp_path):
    episodes = random_episodes(np.random.default_rng(1), 5, 64, 7)
    path = write(tmp_path / "d.mcap", episodes, 64, 7)
    data = load_dataset(path)
    steps, summaries = [], []
    with open(path, "rb") as stream:
        for _, channel, _, proto in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            (steps if channel.topic == STEP_TOPIC else summaries).append(proto)
    assert len(steps) == data.num_steps and len(summaries) == data.num_episodes
    assert np.array_equal(np.array([list(s.obs) for s in steps], np.float32), data.obs)
    assert np.array_equal(np.array([list(s.action) for s in steps], np.float32), data.actions)
    assert np.array_equal(np.array([s.reward for s in steps], np.float32), data.rewards)
    assert [s.terminated for s in steps] == data.terminated.tolist()
    assert [s.truncated for s in steps] == data.truncated.tolist()
    assert [s.success for s in steps] == data.success.tolist()
    assert [s.t for s in steps] == [t for e in episodes for t in range(e.length)]
    assert np.array_equal(np.array([list(s.final_obs) for s in summaries], np.float32), data.final_obs)
    assert [s.length for s in summaries] == data.episode_lengths.tolist()


def write_foreign(path, episodes, empty_after: int | None = None) -> None:
    """A writer that serializes with protobuf (zeros omitted, so no fixed layout); with
    `empty_after`, an episode of zero steps (only its summary) follows that episode."""
    step_cls, episode_cls = message_classes()
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        writer.add_metadata(METADATA_NAME, make_meta(8, 2).to_record())
        step_ch = writer.register_channel(
            STEP_TOPIC, "protobuf", writer.register_schema(STEP_TYPE, "protobuf", schema_data())
        )
        ep_ch = writer.register_channel(
            EPISODE_TOPIC, "protobuf", writer.register_schema(EPISODE_TYPE, "protobuf", schema_data())
        )
        for k, ep in enumerate(episodes):
            for t in range(ep.length):
                msg = step_cls(
                    episode=ep.episode,
                    t=t,
                    obs=ep.obs[t].tolist(),
                    action=ep.actions[t].tolist(),
                    reward=float(ep.rewards[t]),
                    terminated=bool(ep.terminated[t]),
                    truncated=bool(ep.truncated[t]),
                    success=bool(ep.success[t]),
                )
                writer.add_message(step_ch, t, msg.SerializeToString(), t)
            summary = episode_cls(episode=ep.episode, length=ep.length, final_obs=ep.final_obs.tolist())
            writer.add_message(ep_ch, ep.length, summary.SerializeToString(), ep.length)
            if k == empty_after:
                empty = episode_cls(episode=12345, length=0, final_obs=ep.final_obs.tolist())
                writer.add_message(ep_ch, ep.length + 1, empty.SerializeToString(), ep.length + 1)
        writer.finish()


def test_protobuf_fallback_reads_a_foreign_writer(tmp_path):
    episodes = random_episodes(np.random.default_rng(2), 3, 8, 2)
    path = tmp_path / "foreign.mcap"
    write_foreign(path, episodes)
    data = load_dataset(path)
    assert np.array_equal(data.obs, np.concatenate([e.obs for e in episodes]))
    assert np.array_equal(data.success, np.concatenate([e.success for e in episodes]))
    assert np.array_equal(data.final_obs, np.stack([e.final_obs for e in episodes]))


def test_an_episode_of_zero_steps_reads_alike_streamed_and_loaded(tmp_path):
    """Both readers group records into episodes in one place, so they agree (they did not)."""
    from conftest import run_tdrp

    episodes = random_episodes(np.random.default_rng(4), 3, 8, 2)
    path = tmp_path / "zero.mcap"
    write_foreign(path, episodes, empty_after=0)
    data = load_dataset(path)
    streamed = list(iter_episodes([path]))
    assert data.episode_lengths.tolist() == [episodes[0].length, 0, episodes[1].length, episodes[2].length]
    assert [e.summary.length for e in streamed] == data.episode_lengths.tolist()
    assert np.array_equal(data.obs, np.concatenate([e.obs for e in streamed]))
    assert np.array_equal(data.final_obs, np.stack([e.summary.final_obs for e in streamed]))
    info = run_tdrp("info", path, "--json")
    assert info.code == 0 and info.json()["episodes"] == 4, info.stderr


def test_shipped_dataset_reads(shipped=None):
    from conftest import SHIPPED

    data = load_dataset(SHIPPED)
    assert data.num_episodes == 200 and data.num_steps == 26705  # as datasets/README.md says
    assert data.meta.env_spec == "maze:medium?start=random" and data.meta.policy == "expert"
    assert data.episode_success.all() and data.obs.shape == (26705, 8)
