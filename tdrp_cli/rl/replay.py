"""SAC's replay buffer with the reward model applied when a batch is sampled, not when stored.

The buffer keeps the raw reward of every transition, its real next state (the final state at
an episode's end) and whether it succeeded (so the absorbing form can tell an episode ended at a
failure from one ended at the goal); each sampled batch is shaped by the current reward model in
one batched numpy pass. So an online update of the encoder (Algorithm 1) reshapes every stored
transition, not only the ones collected after it, and a run can swap reward models without
refilling its buffer. With `train --demos` a share of each batch comes from logged episodes kept
beside the buffer (rl/demos.py) and is shaped in the same pass. The distances of each stored
transition are kept until its row is overwritten or the model is swapped (`DistanceCache`).

Saved as plain arrays (`.npz`, read with allow_pickle=False), never SB3's pickled buffer file.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from tdrp_cli.artifacts import atomic_output
from tdrp_cli.errors import ModelFileError
from tdrp_cli.reward.interface import Reward, failure_ends
from tdrp_cli.rl.demos import DemoTransitions, demo_split

BUFFER_FORMAT = "tdrp.replay"
BUFFER_VERSION = 2
_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts", "successes")
# version 1 had no successes: read as every termination a success (no failure charged), which is
# how every form shaped its transitions before the absorbing one
_ARRAYS_OF_VERSION = {1: _ARRAYS[:-1], 2: _ARRAYS}


class DistanceCache:
    """d(s) and d(s') of every stored transition, under the reward model they were computed for.

    A stored transition is sampled a hundred times and more over a run (about batch_size * ln(T/t)
    times by step T for the one added at t), and its distances change only when its row is
    overwritten or the model is swapped (an online update makes a new one): so each is computed
    once per model, not once per sample (`make bench`'s bench_reward: a guarded model's pass over a
    batch of 256 costs 20 times what the cache's lookup does). A model is never changed in place.
    Keyed by row: the buffer's rows first, then the demos'."""

    def __init__(self, size: int):
        self.resize(size)

    def resize(self, size: int) -> None:
        self.known = np.zeros(size, bool)
        self.values: np.ndarray | None = None  # (size, 2), in the dtype the model's distances come in
        self.model: Reward | None = None

    def forget(self, keys: np.ndarray | slice = slice(None)) -> None:
        self.known[keys] = False

    def distances(self, reward: Reward, keys: np.ndarray, obs: np.ndarray, next_obs: np.ndarray):
        """(d(s), d(s')) of these rows, computed for those not known under `reward`."""
        if reward is not self.model:  # another model: every distance is stale
            self.forget()
            self.model = reward
        stale = np.flatnonzero(~self.known[keys])
        if len(stale):
            new, first = np.unique(keys[stale], return_index=True)  # a row drawn twice, computed once
            at = stale[first]
            fresh = reward.distance(np.concatenate([obs[at], next_obs[at]]))
            if self.values is None or self.values.dtype != fresh.dtype:
                self.values = np.zeros((len(self.known), 2), fresh.dtype)
            self.values[new] = np.stack([fresh[: len(at)], fresh[len(at) :]], axis=1)
            self.known[new] = True
        known = self.values[keys]
        return known[:, 0], known[:, 1]


class ShapedReplayBuffer(ReplayBuffer):
    """SB3's ReplayBuffer whose sampled rewards are r' = shape(r, d(s), d(s')) of `reward()`."""

    reward_source: Callable[[], Reward | None] = staticmethod(lambda: None)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.successes = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.demos: DemoTransitions | None = None
        self.demo_ratio = 0.0
        self.distance_cache = DistanceCache(self._first_demo_key)

    def mix_demos(self, demos: DemoTransitions | None, ratio: float) -> None:
        """Draw `ratio` of every batch from `demos` (None: every transition is the policy's)."""
        self.demos, self.demo_ratio = demos, ratio
        self.distance_cache.resize(self._first_demo_key + (len(demos) if demos is not None else 0))

    @property
    def _first_demo_key(self) -> int:
        """The demos' rows follow the buffer's in the distance cache."""
        return self.buffer_size * self.n_envs

    def sample(self, batch_size: int, env=None) -> ReplayBufferSamples:
        if self.demos is None:
            return super().sample(batch_size, env)
        from_demos = demo_split(batch_size, self.demo_ratio)
        own = self._rows(np.random.randint(0, self.used(), size=batch_size - from_demos))
        index = np.random.randint(0, len(self.demos), size=from_demos)
        theirs = {**self.demos.rows(index, _ARRAYS), "keys": self._first_demo_key + index}
        return self._shaped({name: np.concatenate([own[name], theirs[name]]) for name in own}, env)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        self.successes[self.pos] = [info.get("success", False) for info in infos]
        self.distance_cache.forget(slice(self.pos * self.n_envs, (self.pos + 1) * self.n_envs))
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> ReplayBufferSamples:
        return self._shaped(self._rows(batch_inds), env)

    def _rows(self, batch_inds: np.ndarray) -> dict[str, np.ndarray]:
        """The stored arrays at these rows, each row's env drawn at random (as SB3 samples), and
        their keys in the distance cache."""
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        rows = {name: getattr(self, name)[batch_inds, env_indices] for name in _ARRAYS}
        return {**rows, "keys": batch_inds * self.n_envs + env_indices}

    def _shaped(self, rows: dict[str, np.ndarray], env=None) -> ReplayBufferSamples:
        """A batch of `_rows`, its rewards shaped by the current reward model (the distances not
        yet known under it computed in one pass)."""
        obs, next_obs, rewards = rows["observations"], rows["next_observations"], rows["rewards"]
        dones, timeouts = rows["dones"], rows["timeouts"]
        reward = self.reward_source()
        if reward is not None:
            before, after = self.distance_cache.distances(reward, rows["keys"], obs, next_obs)
            failed = failure_ends(dones, timeouts, rows["successes"])
            rewards = reward.shape(rewards.astype(np.float64), before, after, failed)
        data = (
            self._normalize_obs(obs, env),
            rows["actions"],
            self._normalize_obs(next_obs, env),
            # dones that are time-outs are not terminal (SB3 keeps them apart)
            (dones * (1 - timeouts)).reshape(-1, 1),
            self._normalize_reward(np.asarray(rewards, np.float32).reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))

    def used(self) -> int:
        """Rows holding transitions."""
        return self.buffer_size if self.full else self.pos


def save_buffer(buffer: ShapedReplayBuffer, path: Path) -> None:
    """The filled rows of `buffer` as plain arrays, written atomically."""
    rows = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {name: getattr(buffer, name)[:rows] for name in _ARRAYS}
    header = np.array([BUFFER_VERSION, buffer.buffer_size, buffer.pos, int(buffer.full), buffer.n_envs], np.int64)
    with atomic_output(path) as tmp, open(tmp, "wb") as stream:
        np.savez(stream, format=np.array(BUFFER_FORMAT), header=header, **arrays)


def load_buffer(buffer: ShapedReplayBuffer, path: Path) -> int:
    """Fill `buffer` from `save_buffer`'s file (this version or an earlier one); returns the
    transitions restored."""
    try:
        with np.load(path, allow_pickle=False) as stored:
            if str(stored["format"]) != BUFFER_FORMAT:
                raise ModelFileError(f"{path}: not a tdrp replay buffer")
            version, size, pos, full, n_envs = (int(v) for v in stored["header"])
            if version not in _ARRAYS_OF_VERSION:
                readable = ", ".join(map(str, _ARRAYS_OF_VERSION))
                raise ModelFileError(f"{path}: replay buffer version {version}, this tdrp reads {readable}")
            if (size, n_envs) != (buffer.buffer_size, buffer.n_envs):
                raise ModelFileError(
                    f"{path}: a buffer of {size} x {n_envs} envs, the run's is {buffer.buffer_size} x {buffer.n_envs}"
                )
            for name in _ARRAYS_OF_VERSION[version]:
                values = stored[name]
                getattr(buffer, name)[: len(values)] = values
            if "successes" not in _ARRAYS_OF_VERSION[version]:
                rows = size if full else pos
                buffer.successes[:rows] = buffer.dones[:rows] * (1 - buffer.timeouts[:rows])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ModelFileError(f"{path}: unreadable replay buffer ({str(exc).splitlines()[0][:120]})") from None
    buffer.pos, buffer.full = pos, bool(full)
    buffer.distance_cache.forget()  # its rows hold other transitions now
    return (size if full else pos) * n_envs
