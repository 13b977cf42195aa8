"""Scripted experts for robosuite Lift and Door: waypoints in the world frame, tracked with the
Panda's default OSC_POSE arm controller (delta actions in the robot base frame, scaled to [-1, 1]).

They read privileged state (object and end-effector poses) from the raw robosuite env and ignore
the observation, so they work unchanged behind any observation wrapper.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from tdrp_cli.errors import EnvSpecError

OPEN, CLOSED = -1.0, 1.0
ARM_DIMS = 6  # OSC_POSE: dx, dy, dz, then an axis-angle rotation; the gripper follows
# End-effector pointing down with the fingers spreading along world y (eef x is the finger axis).
DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Axis * angle of a rotation matrix (the form OSC takes orientation deltas in)."""
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-9:  # angle ~ pi: any consistent axis will do for a servo step
        axis = np.sqrt(np.clip((np.diag(rot) + 1.0) / 2.0, 0.0, None))
        norm = np.linalg.norm(axis)
    return axis / norm * angle


class _Arm:
    """Turns world-frame pose targets into OSC_POSE delta actions for robot 0's right arm."""

    def __init__(self, raw_env: Any) -> None:
        robot = raw_env.robots[0]
        controller = robot.part_controllers["right"]
        if type(controller).__name__ != "OperationalSpaceController" or controller.input_type != "delta":
            raise EnvSpecError("robosuite experts need the default OSC_POSE arm controller with delta input")
        self.sim = raw_env.sim
        self.site_id = robot.eef_site_id["right"]
        self.base_id = self.sim.model.body_name2id(robot.robot_model.root_body)
        self.scale = np.asarray(controller.output_max, dtype=float) / np.asarray(controller.input_max, dtype=float)

    @property
    def pos(self) -> np.ndarray:
        return self.sim.data.site_xpos[self.site_id].copy()

    @property
    def mat(self) -> np.ndarray:
        return self.sim.data.site_xmat[self.site_id].reshape(3, 3).copy()

    def action(self, target_pos: np.ndarray, target_mat: np.ndarray, gain: float = 1.0) -> np.ndarray:
        """One step toward the target pose: the error, in the base frame, in controller units."""
        base = self.sim.data.body_xmat[self.base_id].reshape(3, 3)
        dpos = base.T @ (target_pos - self.pos)
        drot = base.T @ _rotation_vector(target_mat @ self.mat.T)
        return np.clip(gain * np.concatenate([dpos, drot]) / self.scale, -1.0, 1.0)


@dataclass
class Waypoint:
    """A pose target (recomputed each step, so it can follow objects) and when to move on."""

    pos: Callable[[], np.ndarray]
    gripper: float
    tol: float = 0.01  # metres from the target that count as reached
    rot_tol: float = 0.2  # and radians from the target orientation
    min_steps: int = 0  # e.g. to let the gripper close
    max_steps: int = 100  # give up waiting and move on (the noise may keep it from settling)
    gain: float = 1.0
    mat: Callable[[], np.ndarray] | None = None  # None: keep the episode's orientation
    until: Callable[[], bool] | None = None  # replaces "reached" for targets that lead the arm


class ScriptedExpert:
    """Steps through `waypoints()` in order, holding the last; Gaussian noise on the arm action
    from an rng seeded in `reset`, so episodes differ but stay reproducible."""

    name = "expert"
    noise_std = 0.1

    def __init__(self, env: gym.Env) -> None:
        self.raw = env.get_wrapper_attr("robosuite_env")
        self.rng = np.random.default_rng()
        self._plan: list[Waypoint] = []
        self._index = 0
        self._steps = 0

    def reset(self, seed: int) -> None:
        """Call after `env.reset`: the plan is built from the new episode's scene."""
        self.rng = np.random.default_rng([seed, 0xE4E7])
        self.arm = _Arm(self.raw)  # rebuilt: a hard reset replaces the sim
        self.orientation = self._orientation()
        self._plan = self.waypoints()
        self._index = 0
        self._steps = 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        waypoint = self._current()
        target_mat = waypoint.mat() if waypoint.mat else self.orientation
        arm = self.arm.action(waypoint.pos(), target_mat, waypoint.gain)
        arm = np.clip(arm + self.rng.normal(0.0, self.noise_std, ARM_DIMS), -1.0, 1.0)
        return np.concatenate([arm, [waypoint.gripper]]).astype(np.float32)

    def _current(self) -> Waypoint:
        """The active waypoint, moving on once it is reached (and held `min_steps`) or timed out."""
        while self._index < len(self._plan) - 1:
            waypoint = self._plan[self._index]
            reached = waypoint.until() if waypoint.until is not None else self._reached(waypoint)
            if (reached and self._steps >= waypoint.min_steps) or self._steps >= waypoint.max_steps:
                self._index += 1
                self._steps = 0
            else:
                break
        self._steps += 1
        return self._plan[self._index]

    def _reached(self, waypoint: Waypoint) -> bool:
        target_mat = waypoint.mat() if waypoint.mat else self.orientation
        rot_error = np.linalg.norm(_rotation_vector(target_mat @ self.arm.mat.T))
        return np.linalg.norm(waypoint.pos() - self.arm.pos) < waypoint.tol and rot_error < waypoint.rot_tol

    def _orientation(self) -> np.ndarray:
        return DOWN

    def waypoints(self) -> list[Waypoint]:
        raise NotImplementedError


class LiftExpert(ScriptedExpert):
    """Above the cube, down around it, close, lift."""

    def _cube(self) -> np.ndarray:
        return self.raw.sim.data.body_xpos[self.raw.cube_body_id].copy()

    def _orientation(self) -> np.ndarray:
        """Fingers square to the cube's faces: its yaw folded into [-45, 45] degrees."""
        quat = self.raw.sim.data.body_xquat[self.raw.cube_body_id]  # w, x, y, z
        w, x, y, z = quat
        yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        yaw = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
        return _rot_z(yaw) @ DOWN

    def waypoints(self) -> list[Waypoint]:
        lift_to = self._cube() + np.array([0.0, 0.0, 0.25])
        return [
            Waypoint(lambda: self._cube() + [0.0, 0.0, 0.10], OPEN, tol=0.02, max_steps=60),
            Waypoint(self._cube, OPEN, tol=0.01, max_steps=60),
            Waypoint(self._cube, CLOSED, tol=np.inf, rot_tol=np.inf, min_steps=15),
            Waypoint(lambda: lift_to, CLOSED, max_steps=10**9),
        ]


class DoorExpert(ScriptedExpert):
    """In front of the handle, in around it, close, turn the handle down (unlatch), pull.

    Once grasped, targets lead the grasped point along the circle the handle (then the door)
    turns on, and the hand turns with the handle, so the arm follows the mechanism.
    """

    unlatched = 1.35  # rad of handle turn after which the latch clears the frame (measured: ~1.3)
    lead = 0.04  # m ahead of the grasped point along the mechanism's circle
    pull_gain = 1.5  # stiffer than tracking: the hinge has friction, too hard a pull slips the grasp

    def _body(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        body_id = self.raw.sim.model.body_name2id(name)
        data = self.raw.sim.data
        return data.body_xpos[body_id].copy(), data.body_xmat[body_id].reshape(3, 3).copy()

    def _joint(self, name: str) -> tuple[np.ndarray, np.ndarray, float]:
        """Anchor, axis (world) and position of a door joint."""
        sim = self.raw.sim
        joint_id = sim.model.joint_name2id(name)
        qpos = float(sim.data.qpos[sim.model.jnt_qposadr[joint_id]])
        return sim.data.xanchor[joint_id].copy(), sim.data.xaxis[joint_id].copy(), qpos

    def _handle(self) -> np.ndarray:
        return np.asarray(self.raw._handle_xpos, dtype=float).copy()

    def _orientation(self) -> np.ndarray:
        """Hand level, pointing at the door along the handle's axis, fingers above and below the
        bar: from above, the hand (wide along its finger axis) would hit the door panel."""
        _, latch = self._body(self.raw.door.latch_body)
        point = latch[:, 1] * [1.0, 1.0, 0.0]  # the latch turns about its y axis, into the door
        point /= np.linalg.norm(point)
        fingers = np.array([0.0, 0.0, 1.0])
        return np.column_stack([fingers, np.cross(point, fingers), point])

    def _grasp(self) -> tuple[np.ndarray, np.ndarray]:
        """The grasp (hand position, orientation) in the latch body's frame, taken the first
        time it is asked for (once the gripper has closed), to follow the handle from then on."""
        if self._grasp_local is None:
            pos, mat = self._body(self.raw.door.latch_body)
            self._grasp_local = (mat.T @ (self.arm.pos - pos), mat.T @ self.arm.mat)
        return self._grasp_local

    def _grasped_point(self) -> np.ndarray:
        pos, mat = self._body(self.raw.door.latch_body)
        return pos + mat @ self._grasp()[0]

    def _hand(self) -> np.ndarray:
        return self._body(self.raw.door.latch_body)[1] @ self._grasp()[1]

    def _tangent(self, joint: str) -> np.ndarray:
        """Unit direction the grasped point moves in when `joint` opens further."""
        anchor, axis, _ = self._joint(joint)
        tangent = np.cross(axis, self._grasped_point() - anchor)
        return tangent / max(np.linalg.norm(tangent), 1e-9)

    def _turn_target(self) -> np.ndarray:
        return self._grasped_point() + self.lead * self._tangent(self.raw.door.joints[1])

    def _pull_target(self) -> np.ndarray:
        """Along the door's swing, and a little further down on the handle (if it has a latch)
        so the latch cannot catch again."""
        hinge, *latch = self.raw.door.joints
        target = self._grasped_point() + self.lead * self._tangent(hinge)
        return target + 0.01 * self._tangent(latch[0]) if latch else target

    def _handle_turned(self) -> bool:
        return self._joint(self.raw.door.joints[1])[2] > self.unlatched

    def waypoints(self) -> list[Waypoint]:
        self._grasp_local: tuple[np.ndarray, np.ndarray] | None = None
        front = -0.10 * self.orientation[:, 2]
        start = self.arm.pos
        # Yaw the down-pointing hand half a turn first (in two steps, so OSC turns it the way
        # meant): the wrist then has room to roll both into the side grasp and with the handle.
        quarter, half = _rot_z(np.pi / 2) @ DOWN, _rot_z(np.pi) @ DOWN
        turn = Waypoint(self._turn_target, CLOSED, mat=self._hand, until=self._handle_turned, max_steps=80)
        return [
            Waypoint(lambda: start, OPEN, tol=0.05, mat=lambda: quarter, max_steps=40),
            Waypoint(lambda: start, OPEN, tol=0.05, mat=lambda: half, max_steps=40),
            Waypoint(lambda: self._handle() + front, OPEN, tol=0.02, rot_tol=0.1, max_steps=80),
            Waypoint(self._handle, OPEN, tol=0.01, rot_tol=0.1, max_steps=60),
            Waypoint(self._handle, CLOSED, tol=np.inf, rot_tol=np.inf, min_steps=15),
            *([turn] if self.raw.use_latch else []),
            Waypoint(self._pull_target, CLOSED, mat=self._hand, gain=self.pull_gain, max_steps=10**9),
        ]


def make_robosuite_expert(env: gym.Env) -> ScriptedExpert:
    """The scripted expert of a robosuite env; only Lift and Door have one."""
    raw = env.get_wrapper_attr("robosuite_env")
    task = type(raw).__name__
    experts = {"Lift": LiftExpert, "Door": DoorExpert}
    if task not in experts:
        raise EnvSpecError(f"no scripted expert for robosuite:{task}; experts exist for Lift and Door")
    if env.action_space.shape != (ARM_DIMS + 1,):
        raise EnvSpecError(f"robosuite experts drive one arm and gripper (7 action dims), not {env.action_space.shape}")
    return experts[task](env)
