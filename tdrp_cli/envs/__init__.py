"""Env specs -> gymnasium envs with one face: flat float32 obs, `info["success"]`, time-outs as
truncation. `make_env` is the only entry point the rest of tdrp uses."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tdrp_cli.envs.spec import MAX_DISTRACTORS, MAX_STEPS, SPEC_HELP, EnvSpec, parse_env_spec, parse_int
from tdrp_cli.envs.wrappers import Distractors, FlatFloat32, SuccessInfo, action_names
from tdrp_cli.errors import EnvSpecError

COMMON_OPTIONS = ("distractors", "max_steps")

__all__ = ["SPEC_HELP", "EnvSpec", "TdrpEnv", "make_env", "make_expert", "observable_columns", "parse_env_spec"]


class TdrpEnv(gym.Wrapper):
    """The outermost wrapper: carries the spec and the facts a dataset records about its env."""

    def __init__(self, env: gym.Env, spec: EnvSpec, control_dt: float, max_steps: int):
        super().__init__(env)
        self.env_spec = spec
        self.control_dt = control_dt
        self.max_steps = max_steps
        self.obs_names: list[str] = list(env.get_wrapper_attr("obs_names"))
        self.action_names = action_names(int(np.prod(env.action_space.shape)))
        if len(self.obs_names) != env.observation_space.shape[0]:
            raise AssertionError("obs_names out of step with the observation space")

    @property
    def family(self) -> str:
        return self.env_spec.family


def make_env(spec: EnvSpec | str) -> TdrpEnv:
    """Build the env a spec names. Raises `EnvSpecError` listing what is valid."""
    if isinstance(spec, str):
        spec = parse_env_spec(spec)
    distractors = parse_int(spec, "distractors", 0, maximum=MAX_DISTRACTORS)
    own = EnvSpec(spec.family, spec.name, {k: v for k, v in spec.options.items() if k not in COMMON_OPTIONS})
    if spec.family == "maze":
        from tdrp_cli.envs.maze import CONTROL_DT, make_maze_env

        env, layout = make_maze_env(own)
        max_steps = parse_int(spec, "max_steps", layout.default_max_steps(), minimum=1, maximum=MAX_STEPS)
        env = gym.wrappers.TimeLimit(FlatFloat32(SuccessInfo(env)), max_steps)
        control_dt = CONTROL_DT
    elif spec.family == "robosuite":
        from tdrp_cli.envs.robosuite_env import make_robosuite_env

        max_steps = parse_int(spec, "max_steps", 500, minimum=1, maximum=MAX_STEPS)
        env = make_robosuite_env(own, horizon=max_steps)
        control_dt = env.get_wrapper_attr("control_dt")
    elif spec.family == "gym":
        from tdrp_cli.envs.gym_env import make_gym_env

        env = make_gym_env(own)
        registered = env.spec.max_episode_steps if env.spec else None
        max_steps = parse_int(spec, "max_steps", registered or 1000, minimum=1, maximum=MAX_STEPS)
        if registered != max_steps:
            env = gym.wrappers.TimeLimit(env, max_steps)
        env = FlatFloat32(SuccessInfo(env))
        control_dt = float(getattr(env.unwrapped, "dt", 0.0) or 1.0 / env.metadata.get("render_fps", 1))
    else:  # parse_env_spec admits only known families
        raise EnvSpecError(f"unknown env family {spec.family!r}; {SPEC_HELP}")
    if distractors:
        env = Distractors(env, distractors)
    return TdrpEnv(env, spec, control_dt, max_steps)


def observable_columns(spec: EnvSpec | str) -> dict[str, str] | None:
    """The observable behind each observation column of the env a spec names (column name ->
    observable, `robot0_proprio-state[46]` -> `robot0_gripper_qpos`), for an env whose flat
    observation concatenates named observables (robosuite); None for the others, or when the env
    cannot be built here."""
    if isinstance(spec, str):
        spec = parse_env_spec(spec)
    if spec.family != "robosuite":
        return None
    try:
        env = make_env(spec)
    except EnvSpecError:
        return None
    try:
        return dict(zip(env.obs_names, env.get_wrapper_attr("column_sources"), strict=True))
    finally:
        env.close()


def make_expert(env: TdrpEnv):
    """The scripted expert of an env family (maze; robosuite Lift, Door, NutAssemblySquare, Wipe, TwoArmPegInHole)."""
    if env.family == "maze":
        from tdrp_cli.envs.maze_expert import MazeExpert

        return MazeExpert(env)
    if env.family == "robosuite":
        from tdrp_cli.envs.robosuite_experts import make_robosuite_expert

        return make_robosuite_expert(env)
    raise EnvSpecError(f"no scripted expert for {env.env_spec}: experts exist for maze and five robosuite tasks")
