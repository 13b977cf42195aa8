"""`robosuite:<Task>[?k=v...]`: a robosuite task behind robosuite's own `GymWrapper`.

On top of the wrapper: float32 observations, `info["success"]`, success as a terminal state,
the horizon as a truncation, and per-episode reseeding that actually reaches robosuite's samplers.
`obs_keys=` chooses the observables the flat observation holds (data such as robomimic's stores
single observables, not the default object-state and proprio-state).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tdrp_cli.envs.spec import EnvSpec, parse_literal
from tdrp_cli.errors import EnvSpecError

ROBOSUITE_LOGGER = "robosuite_logs"  # the name robosuite.utils.log_utils.DefaultLogger uses
# `initialization_noise=<radians>`: Gaussian noise on the robot's initial joints (robosuite's own
# option, given a magnitude; its default is 0.02). Demos from such starts cover the arm's states
# that a learning policy visits and a scripted expert from robosuite's starts never does.
MAX_INITIALIZATION_NOISE = 1.0
RESERVED_OPTIONS = {"horizon": "set max_steps instead", "ignore_done": "episodes must end at max_steps"}
# `obs_keys=a,b,...`: the observables the flat observation concatenates, in that order (GymWrapper's
# `keys`), for data that stores other observables than the default object-state and proprio-state.
OBS_KEYS = "obs_keys"
DEFAULTS: dict[str, Any] = {
    "robots": "Panda",
    "has_renderer": False,
    "has_offscreen_renderer": False,
    "use_camera_obs": False,
    "reward_shaping": False,
    "control_freq": 20,
    "hard_reset": False,
    # Fixes what robosuite draws while building the model (e.g. Wipe's table height), so two
    # `make_env` calls build the same scene; episodes are reseeded in `reset(seed=...)`.
    "seed": 0,
}


def _only_errors(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.ERROR


@contextmanager
def _quiet_robosuite_import() -> Iterator[None]:
    """robosuite warns about a missing private macro file and optional extras at import time;
    its logger resets its own level on creation, so a logger filter is what survives the import."""
    logger = logging.getLogger(ROBOSUITE_LOGGER)
    logger.addFilter(_only_errors)
    try:
        yield
    finally:
        logger.removeFilter(_only_errors)
        logger.setLevel(logging.ERROR)


def _robosuite() -> ModuleType:
    with _quiet_robosuite_import():
        import robosuite
        import robosuite.wrappers  # noqa: F401  (GymWrapper)
    return robosuite


def robosuite_tasks() -> list[str]:
    """The task names robosuite registers (Door, Lift, Wipe, ...)."""
    return sorted(_robosuite().ALL_ENVIRONMENTS)


class RobosuiteAdapter(gym.Wrapper):
    """Gives a `GymWrapper`-ed robosuite env the tdrp face.

    Success ends the episode (by default, with the sparse reward) because a sparse goal task's
    success state is terminal and later tools take successful episodes' last states as goal
    states; reaching the horizon is a time-out, not a terminal state, so it becomes `truncated`.
    """

    def __init__(self, env: gym.Env, terminate_on_success: bool = True) -> None:
        super().__init__(env)
        self.robosuite_env = env.env
        self.terminate_on_success = terminate_on_success
        self.control_dt = 1.0 / float(self.robosuite_env.control_freq)
        self.obs_names = flat_obs_names(self.robosuite_env, env.keys)
        self.observation_space = spaces.Box(-np.inf, np.inf, (len(self.obs_names),), np.float32)
        self.metadata = {"render_modes": []}

    @property
    def column_sources(self) -> list[str]:
        """The observable behind each column of the flat observation (`column_sources`)."""
        return column_sources(self.robosuite_env, self.env.keys)

    @property
    def unwrapped(self) -> gym.Env:
        """The `GymWrapper`: robosuite's `Wrapper.unwrapped` would hand gymnasium a non-gym env."""
        return self.env

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seed = int(seed)
            _reseed_in_place(self.robosuite_env.rng, seed)
        obs, info = self.env.reset(seed=seed, options=options)
        return np.asarray(obs, dtype=np.float32), info

    def step(self, action):
        obs, reward, done, _, info = self.env.step(action)
        success = bool(self.robosuite_env._check_success())
        info["success"] = success
        timed_out = bool(done) and self.robosuite_env.timestep >= self.robosuite_env.horizon
        terminated = (success and self.terminate_on_success) or (bool(done) and not timed_out)
        truncated = timed_out and not terminated
        return np.asarray(obs, dtype=np.float32), float(reward), terminated, truncated, info


def _reseed_in_place(rng: np.random.Generator, seed: int) -> None:
    """robosuite's placement samplers and robot init noise hold references to the env's one
    `rng` (seeded only at construction); resetting its state reaches all of them, where
    `GymWrapper.reset` only seeds the global `np.random`."""
    rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state


def default_robots(task: str) -> list[str]:
    """The robots of a spec without `robots=`: a Panda per arm the task needs."""
    return [DEFAULTS["robots"]] * (2 if task.startswith("TwoArm") else 1)


def observable_sizes(robosuite_env: Any) -> dict[str, int]:
    """Flat size of each observable a built robosuite env reports: what `obs_keys=` may name."""
    return {key: int(np.asarray(value).size) for key, value in robosuite_env.observation_spec().items()}


def flat_obs_names(robosuite_env: Any, keys: list[str]) -> list[str]:
    """`key[i]` per flat dim, in the order `GymWrapper._flatten_obs` concatenates."""
    sizes = observable_sizes(robosuite_env)
    return [f"{key}[{i}]" for key in keys if key in sizes for i in range(sizes[key])]


def column_sources(robosuite_env: Any, keys: list[str]) -> list[str]:
    """The single observable behind each flat dim (`flat_obs_names`' order): a modality such as
    `robot0_proprio-state` concatenates its enabled, active observables in registration order
    (robosuite's `_get_observations`), so `robot0_proprio-state[46]` is `robot0_gripper_qpos`'s
    first dim on a Panda. Lets a caller choose columns by what they mean."""
    sizes = observable_sizes(robosuite_env)
    members: dict[str, list[str]] = {}
    for name, observable in robosuite_env._observables.items():
        if observable.is_enabled() and observable.is_active():
            members.setdefault(f"{observable.modality}-state", []).append(name)
    sources = []
    for key in (k for k in keys if k in sizes):
        for name in members.get(key, [key]):
            sources += [name] * sizes[name]
    return sources


def _obs_keys(spec: EnvSpec) -> list[str] | None:
    """The `obs_keys=` option as a list (None: GymWrapper's default keys)."""
    raw = spec.options.get(OBS_KEYS)
    if raw is None:
        return None
    keys = raw.split(",")
    if not all(keys) or len(set(keys)) != len(keys):
        raise EnvSpecError(f"option {OBS_KEYS}={raw!r} in {spec}: expected distinct observable names joined by ','")
    return keys


def _check_obs_keys(spec: EnvSpec, raw_env: Any, keys: list[str]) -> None:
    valid = observable_sizes(raw_env)
    unknown = [key for key in keys if key not in valid]
    if unknown:
        raw_env.close()
        raise EnvSpecError(
            f"option {OBS_KEYS} in {spec}: {', '.join(unknown)} not observed by {spec.name}; valid: {', '.join(valid)}"
        )


def _make_kwargs(spec: EnvSpec, horizon: int) -> tuple[dict[str, Any], bool]:
    """robosuite.make kwargs (defaults, then the spec's typed options) and terminate_on_success
    (default: with the sparse reward, not with robosuite's dense one)."""
    kwargs: dict[str, Any] = {**DEFAULTS, "robots": default_robots(spec.name)}
    terminate_on_success = None
    for key, raw in spec.options.items():
        if key in RESERVED_OPTIONS:
            raise EnvSpecError(f"option {key} in {spec} is not allowed: {RESERVED_OPTIONS[key]}")
        if key == OBS_KEYS:  # the GymWrapper's, not robosuite.make's
            continue
        value = parse_literal(raw)
        if key == "terminate_on_success":
            if not isinstance(value, bool):
                raise EnvSpecError(f"option terminate_on_success={raw!r} in {spec}: expected true or false")
            terminate_on_success = value
        elif key == "robots" and isinstance(value, str) and "," in value:
            kwargs[key] = value.split(",")
        elif key == "initialization_noise" and isinstance(value, int | float) and not isinstance(value, bool):
            if not 0 <= value <= MAX_INITIALIZATION_NOISE:
                raise EnvSpecError(
                    f"option initialization_noise={raw} in {spec}: expected 0 to {MAX_INITIALIZATION_NOISE} (radians)"
                )
            kwargs[key] = {"magnitude": float(value), "type": "gaussian"}
        else:
            kwargs[key] = value
    kwargs["horizon"] = horizon
    if terminate_on_success is None:
        # robosuite's dense reward pays for being near the goal at every step, and its episodes
        # run to the horizon: ended at a success, hovering by the goal earns more than reaching it
        # (Door: 118 a hovering episode, 57 the episode that opened the door; README)
        terminate_on_success = not kwargs["reward_shaping"]
    return kwargs, terminate_on_success


def _first_line(exc: BaseException) -> str:
    if isinstance(exc, KeyError):  # robosuite's registries answer an unknown name with KeyError
        return f"unknown name {exc}"
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def make_robosuite_env(spec: EnvSpec, horizon: int) -> gym.Env:
    """Build `robosuite:<Task>` with sparse reward and no rendering. Raises `EnvSpecError`."""
    robosuite = _robosuite()
    tasks = robosuite_tasks()
    if spec.name not in tasks:
        raise EnvSpecError(f"unknown robosuite task {spec.name!r}; valid tasks: {', '.join(tasks)}")
    keys = _obs_keys(spec)
    kwargs, terminate_on_success = _make_kwargs(spec, horizon)
    try:
        raw = robosuite.make(spec.name, **kwargs)
    except Exception as exc:  # robosuite raises bare Exception, KeyError, SimulationError, ...
        if not spec.options:  # then our defaults failed: a bug, not a user error
            raise
        raise EnvSpecError(f"{spec}: bad option ({_first_line(exc)})") from None
    if keys is not None:
        _check_obs_keys(spec, raw, keys)
    with warnings.catch_warnings():  # GymWrapper builds float32 Boxes from float64 bounds
        warnings.filterwarnings("ignore", message=".*precision lowered by casting to float32")
        wrapped = robosuite.wrappers.GymWrapper(raw, keys=keys)
    return RobosuiteAdapter(wrapped, terminate_on_success)
