"""SAC's replay buffer with the reward model applied when a batch is sampled, not when stored.

The buffer keeps the raw reward of every transition, its real next state (the final state at
an episode's end) and whether it succeeded (so the absorbing form can tell an episode ended at a
failure from one ended at the goal); each sampled batch is shaped by the current reward model in
one batched numpy pass. So an online update of the encoder (Algorithm 1) reshapes every stored
transition, not only the ones collected after it, and a run can swap reward models without
refilling its buffer. With `train --demos` a share of each batch comes from logged episodes kept
beside the buffer (rl/demos.py) and is shaped in the same pass.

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


class ShapedReplayBuffer(ReplayBuffer):
    """SB3's ReplayBuffer whose sampled rewards are r' = shape(r, d(s), d(s')) of `reward()`."""

    reward_source: Callable[[], Reward | None] = staticmethod(lambda: None)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.successes = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.demos: DemoTransitions | None = None
        self.demo_ratio = 0.0

    def mix_demos(self, demos: DemoTransitions | None, ratio: float) -> None:
        """Draw `ratio` of every batch from `demos` (None: every transition is the policy's)."""
        self.demos, self.demo_ratio = demos, ratio

    def sample(self, batch_size: int, env=None) -> ReplayBufferSamples:
        if self.demos is None:
            return super().sample(batch_size, env)
        from_demos = demo_split(batch_size, self.demo_ratio)
        own = self._rows(np.random.randint(0, self.used(), size=batch_size - from_demos))
        theirs = self.demos.rows(np.random.randint(0, len(self.demos), size=from_demos), _ARRAYS)
        return self._shaped({name: np.concatenate([own[name], theirs[name]]) for name in own}, env)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        self.successes[self.pos] = [info.get("success", False) for info in infos]
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> ReplayBufferSamples:
        return self._shaped(self._rows(batch_inds), env)

    def _rows(self, batch_inds: np.ndarray) -> dict[str, np.ndarray]:
        """The stored arrays at these rows, each row's env drawn at random (as SB3 samples)."""
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return {name: getattr(self, name)[batch_inds, env_indices] for name in _ARRAYS}

    def _shaped(self, rows: dict[str, np.ndarray], env=None) -> ReplayBufferSamples:
        """A batch of `_rows`, its rewards shaped by the current reward model in one pass."""
        obs, next_obs, rewards = rows["observations"], rows["next_observations"], rows["rewards"]
        dones, timeouts = rows["dones"], rows["timeouts"]
        reward = self.reward_source()
        if reward is not None:
            distance = reward.distance(np.concatenate([obs, next_obs]))
            failed = failure_ends(dones, timeouts, rows["successes"])
            rewards = reward.shape(rewards.astype(np.float64), distance[: len(obs)], distance[len(obs) :], failed)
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
    return (size if full else pos) * n_envs
