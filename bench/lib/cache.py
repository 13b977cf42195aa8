"""What the benchmarks make once and reuse: datasets, encoders and PPO runs, keyed by what makes them.

Everything lives under a cache root: `cache_root()` (the user's cache directory, or the directory $TDRP_BENCH_CACHE
names) unless a benchmark is given its own (bench_paper's --out). An entry is named
`<prefix>-<digest>`: the digest hashes the entry's configuration (a dataset's CollectConfig, an
encoder's FitConfig and training data, a run's TrainConfig and reward), the prefix is a readable
hint only. Entries are looked up by digest whatever their prefix, so the same configuration always
finds its entry and two configurations never share one. Paths inside a configuration are hashed
relative to the cache root or the project, so a cache that moves keeps its keys.

A run counts as done when its RunDir is finished; a directory without a finished summary is an
interrupted run, resumed from its newest checkpoint if it has one, else started again.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from tdrp_cli.collect import CollectConfig, collect
from tdrp_cli.data.reader import Dataset
from tdrp_cli.encoder.fit import FitConfig, fit_encoder
from tdrp_cli.encoder.io import encoder_fingerprint, load_encoder, save_encoder
from tdrp_cli.encoder.model import Encoder
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rl.presets import LearnerPreset
from tdrp_cli.rl.run_dir import RunDir
from tdrp_cli.rl.train import TrainConfig, train

ROOT = Path(__file__).resolve().parents[2]  # the project
CACHE_VARIABLE = "TDRP_BENCH_CACHE"
DIGEST_CHARS = 12


def cache_root() -> Path:
    """Where the benchmarks keep what they make: $TDRP_BENCH_CACHE if set, else tdrp/bench in the
    user's cache directory ($XDG_CACHE_HOME, default ~/.cache). Outside the work tree, so hours of
    runs survive a fresh checkout or `make clean`, as pip's and torch's caches do."""
    given = os.environ.get(CACHE_VARIABLE)
    if given:
        return Path(given).expanduser().resolve()
    return (Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache").expanduser() / "tdrp" / "bench").resolve()


def _recorded(value: object) -> object:
    """How a digest sees a value JSON cannot hold: a learner preset by its record (so a setting added
    later, at its default, changes no key), anything else by its text."""
    return value.to_dict() if isinstance(value, LearnerPreset) else str(value)


def kept_beside(report: Path, name: str) -> Path:
    """Where a bench keeps the figures its report is made of (rows, curves, evaluations: kilobytes):
    in the results folder beside the report, in the project and committed with it, not in the cache,
    which is lost with its machine. A machine whose cache is empty rewrites the same report from
    them; what is large (data, encoders, policies) stays in the cache."""
    return report.parent / "results" / name


def digest(record: object, root: Path) -> str:
    """A stable hash of a JSON-able record; paths under `root` or the project count relative to them."""
    text = json.dumps(record, sort_keys=True, default=_recorded)
    for base, name in ((root.resolve(), "<cache>"), (ROOT, "<project>")):  # the cache first: it may be inside
        text = text.replace(str(base), name)
    return hashlib.sha256(text.encode()).hexdigest()[:DIGEST_CHARS]


def array_digest(values: np.ndarray | torch.Tensor | None) -> str | None:
    if values is None:
        return None
    array = np.ascontiguousarray(values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else values)
    return hashlib.sha256(f"{array.dtype}{array.shape}".encode() + array.tobytes()).hexdigest()[:DIGEST_CHARS]


def entry(folder: Path, prefix: str, key: str, suffix: str = "") -> Path:
    """The entry of digest `key` in `folder`: the one there, whatever its prefix, else a new name."""
    found = sorted(folder.glob(f"*{key}{suffix}")) if folder.is_dir() else []
    return found[0] if found else folder / (f"{prefix}-{key}{suffix}" if prefix else f"{key}{suffix}")


# ---------------------------------------------------------------- datasets


def collected(
    root: Path,
    prefix: str,
    env: str,
    policy: str = "random",
    episodes: int = 10,
    seed: int = 0,
    max_steps: int | None = None,
    action_noise: float = 0.0,
) -> Path:
    """The dataset this CollectConfig collects (root/data/<prefix>-<digest>.mcap), collected first
    unless it is there."""
    root = root.resolve()
    config = CollectConfig(env, Path(), policy, episodes, seed, max_steps, action_noise=action_noise)
    record = {k: v for k, v in asdict(config).items() if k not in ("output", "force")}
    if not action_noise:  # as keys made before the option existed
        del record["action_noise"]
    key = digest(record, root)
    path = entry(root / "data", prefix, key, ".mcap")
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        if collect(replace(config, output=path)).interrupted:  # a short dataset is not this config's
            path.unlink(missing_ok=True)
            raise KeyboardInterrupt(f"collecting {path} was interrupted")
    return path


# ---------------------------------------------------------------- encoders


def fitted(
    root: Path, prefix: str, data: Dataset, config: FitConfig, cached_only: bool = False
) -> tuple[Encoder, float] | None:
    """The encoder `config` fits on `data` (root/encoders/<prefix>-<digest>.pt, keyed by the FitConfig
    and the data's dataset ids) and the seconds its fit took, fitted first unless it is there
    (with `cached_only`, None instead: a report draws what is there and fits nothing)."""
    root = root.resolve()
    shards = [[meta.dataset_id, meta.shard] for meta in data.metas]
    key = digest({"fit": config.to_dict(), "data": shards, "steps": data.num_steps}, root)
    path = entry(root / "encoders", prefix, key, ".pt")
    if path.exists():
        encoder, payload = load_encoder(path)
        return encoder, float(payload["train"]["seconds"])
    if cached_only:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    encoder = fit_encoder(data, config).encoder
    seconds = time.perf_counter() - started
    save_encoder(path, encoder, config.method, config.to_dict() | {"seconds": seconds}, {"datasets": shards}, {})
    return encoder, seconds


# ---------------------------------------------------------------- training runs (PPO or SAC)


def reward_key(reward: object | None) -> dict | None:
    """What a reward contributes to a run's key: its describe(), and for a RewardModel the
    identity of its encoder, centres and goal states (two models can describe alike)."""
    if reward is None:
        return None
    record = {"class": type(reward).__name__, **reward.describe()}
    if isinstance(reward, RewardModel):
        record |= {
            "encoder": encoder_fingerprint(reward.encoder),
            "centres": array_digest(reward.centres),
            "goal_states": array_digest(reward.goal_states),
            "preset": reward.preset,
            "step": reward.step,
            # only where there is one, so runs keyed before supports existed stay found
            **({"support_states": array_digest(reward.support.states)} if reward.support else {}),
        }
    return record


def run_key(config: TrainConfig, reward: object | None, root: Path) -> str:
    """The digest of what determines a run: its TrainConfig but the run directory, and its reward."""
    record = {k: v for k, v in config.to_dict().items() if k != "run_dir"}
    return digest(record | {"reward": reward_key(reward)}, root)


def run_entry(root: Path, prefix: str, reward: object | None = None, **fields) -> tuple[RunDir, TrainConfig]:
    """The run directory of TrainConfig(**fields) with `reward` (root/runs/<prefix>-<digest>),
    whether or not it has been trained, and that config."""
    root = root.resolve()
    config = TrainConfig(run_dir=root / "runs", **fields)
    return RunDir(entry(root / "runs", prefix, run_key(config, reward, root)), config.algo), config


def trained(root: Path, prefix: str, reward: object | None = None, **fields) -> RunDir:
    """The finished run of TrainConfig(**fields) with `reward` (`run_entry`), trained, or resumed,
    first unless it is done."""
    run, config = run_entry(root, prefix, reward, **fields)
    if run.is_finished():
        return run
    resume = run.is_run() and run.latest_checkpoint() is not None
    if run.path.exists() and not resume:  # interrupted before its first checkpoint: start again
        shutil.rmtree(run.path)
    run.path.parent.mkdir(parents=True, exist_ok=True)
    if train(replace(config, run_dir=run.path, resume=resume), reward=reward).interrupted:
        raise KeyboardInterrupt(f"{run.path}: interrupted; rerun the benchmark to resume it")
    return run


def curve_and_seconds(run: RunDir) -> tuple[dict, float]:
    """A finished run's learning curve (its columns) and its training wall time."""
    return run.read_curve(), float(json.loads(run.summary.read_text())["seconds"])
