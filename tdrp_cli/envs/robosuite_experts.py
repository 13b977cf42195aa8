"""Scripted experts for robosuite Lift, Door, NutAssemblySquare, Wipe and TwoArmPegInHole:
waypoints in the world frame, tracked with the Panda's default OSC_POSE arm controller (delta
actions in the robot base frame, scaled to [-1, 1]), one arm per robot (TwoArmPegInHole drives two).

They read privileged state (object, marker and end-effector poses) from the raw robosuite env and
ignore the observation, so they work unchanged behind any observation wrapper.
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
    """Turns world-frame pose targets into OSC_POSE delta actions for one robot's right arm."""

    def __init__(self, raw_env: Any, index: int = 0) -> None:
        robot = raw_env.robots[index]
        controller = robot.part_controllers["right"]
        if type(controller).__name__ != "OperationalSpaceController" or controller.input_type != "delta":
            raise EnvSpecError("robosuite experts need the default OSC_POSE arm controller with delta input")
        self.sim = raw_env.sim
        self.site_id = robot.eef_site_id["right"]
        self.base_id = self.sim.model.body_name2id(robot.robot_model.root_body)
        self.scale = np.asarray(controller.output_max, dtype=float) / np.asarray(controller.input_max, dtype=float)
        self.gripper_dims = robot.action_dim - ARM_DIMS  # 1 for the Panda's hand, 0 without an actuated gripper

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
    keep: Callable[[], bool] | None = None  # once false (say, the object slipped), the plan starts over
    # Pose targets (position, orientation) of the other robots' arms in two-arm tasks; None: they
    # hold the pose they had at reset. "Reached" and the gain are about robot 0's arm.
    others: Callable[[], list[tuple[np.ndarray, np.ndarray]]] | None = None


class ScriptedExpert:
    """Steps through `waypoints()` in order, holding the last; Gaussian noise on the arm actions
    from an rng seeded in `reset`, so episodes differ but stay reproducible. One arm (and gripper,
    if it has one) per robot, in the env's action order: robot 0's arm, its gripper, robot 1's ..."""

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
        # Rebuilt every episode: a hard reset replaces the sim.
        self.arms = [_Arm(self.raw, index) for index in range(len(self.raw.robots))]
        self.arm = self.arms[0]
        self.holds = [(arm.pos, arm.mat) for arm in self.arms[1:]]
        self._start_over()

    def _start_over(self) -> None:
        self.orientation = self._orientation()
        self._plan = self.waypoints()
        self._index = 0
        self._steps = 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        waypoint = self._current()
        targets = [(waypoint.pos(), waypoint.mat() if waypoint.mat else self.orientation)]
        targets += waypoint.others() if waypoint.others else self.holds
        parts = []
        for arm, (pos, mat) in zip(self.arms, targets, strict=True):
            action = arm.action(pos, mat, waypoint.gain)
            parts.append(np.clip(action + self.rng.normal(0.0, self.noise_std, ARM_DIMS), -1.0, 1.0))
            parts.append(np.full(arm.gripper_dims, waypoint.gripper))
        return np.concatenate(parts).astype(np.float32)

    def _current(self) -> Waypoint:
        """The active waypoint, moving on once it is reached (and held `min_steps`) or timed out."""
        keep = self._plan[self._index].keep
        if keep is not None and not keep():
            self._start_over()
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


def _yaw(mat: np.ndarray) -> float:
    """Heading of a body's x axis about world z."""
    return float(np.arctan2(mat[1, 0], mat[0, 0]))


def _fold(angle: float, period: float) -> float:
    """`angle` moved by whole periods into [-period / 2, period / 2)."""
    return (angle + period / 2) % period - period / 2


class NutAssemblySquareExpert(ScriptedExpert):
    """Down around the square nut's handle, close, lift the nut above the square peg, turn it square
    to the peg, lower it onto the peg, open and back off."""

    carry = 0.05  # m of nut clearance over the peg top while carried
    seated = 0.03  # m above the table: the nut is down the peg (robosuite's success: under 0.05 m)
    grasp_x = 0.065  # m from the nut's centre along its handle (which spans 0.044 to 0.079 clear of the ring)

    def _nut(self) -> tuple[np.ndarray, np.ndarray]:
        body_id = self.raw.obj_body_id[self.raw.nuts[self.raw.nut_id].name]
        data = self.raw.sim.data
        return data.body_xpos[body_id].copy(), data.body_xmat[body_id].reshape(3, 3).copy()

    def _grasp_point(self) -> np.ndarray:
        """On the handle, out past its middle: the fingers (2 cm wide) then clear the nut's ring."""
        pos, mat = self._nut()
        return pos + mat @ [self.grasp_x, 0.0, 0.0]

    def _held(self) -> bool:
        return bool(np.linalg.norm(self._grasp_point() - self.arm.pos) < 0.03)

    def _peg(self) -> np.ndarray:
        return self.raw.sim.data.body_xpos[self.raw.peg1_body_id].copy()

    def _orientation(self) -> np.ndarray:
        """Fingers closing across the handle (along the nut's y axis), the nearer of the two ways."""
        return _rot_z(_fold(_yaw(self._nut()[1]), np.pi)) @ DOWN

    def _carry(self, pos: Callable[[], np.ndarray]) -> dict[str, Callable[[], np.ndarray]]:
        """Hand targets that move the held nut to `pos()`, square to the peg: the hand moved by the
        nut's position error and turned by its yaw error (feedback on the nut, so slip is corrected)."""

        def hand_pos() -> np.ndarray:
            return self.arm.pos + pos() - self._nut()[0]

        def hand_mat() -> np.ndarray:
            yaw_error = _fold(-_yaw(self._nut()[1]), np.pi / 2)  # the peg is square to the world axes
            return _rot_z(yaw_error) @ self.arm.mat

        return {"pos": hand_pos, "mat": hand_mat}

    def waypoints(self) -> list[Waypoint]:
        model = self.raw.sim.model
        table = float(self.raw.table_offset[2])
        peg_top = self._peg()[2] + float(model.geom_size[model.body_geomadr[self.raw.peg1_body_id], 2])
        carry = np.array([0.0, 0.0, peg_top + self.carry])  # the nut's centre, over its half thickness

        def lifted() -> np.ndarray:
            return self._nut()[0] * [1.0, 1.0, 0.0] + carry

        def over_peg() -> np.ndarray:
            return self._peg() * [1.0, 1.0, 0.0] + carry

        def on_peg() -> np.ndarray:  # aimed 1 cm under `seated`, so the nut gets there
            return self._peg() * [1.0, 1.0, 0.0] + [0.0, 0.0, table + self.seated - 0.01]

        def seated() -> bool:
            return bool(self._nut()[0][2] < table + self.seated)

        return [
            Waypoint(lambda: self._grasp_point() + [0.0, 0.0, 0.08], OPEN, tol=0.005, rot_tol=0.05, max_steps=80),
            Waypoint(self._grasp_point, OPEN, tol=0.005, rot_tol=0.05, max_steps=60),
            Waypoint(self._grasp_point, CLOSED, tol=np.inf, rot_tol=np.inf, min_steps=15),
            Waypoint(gripper=CLOSED, **self._carry(lifted), tol=0.03, rot_tol=np.inf, max_steps=60, keep=self._held),
            Waypoint(gripper=CLOSED, **self._carry(over_peg), tol=0.004, rot_tol=0.05, max_steps=120, keep=self._held),
            Waypoint(gripper=CLOSED, **self._carry(on_peg), until=seated, max_steps=80),
            Waypoint(lambda: self.arm.pos, OPEN, tol=np.inf, rot_tol=np.inf, min_steps=10),
            Waypoint(lambda: over_peg() + [0.0, 0.0, 0.1], OPEN, max_steps=10**9),
        ]


class WipeExpert(ScriptedExpert):
    """Onto the table at the start of the dirt path, then along it pressing lightly, aimed a few
    markers past the first one not yet wiped (robosuite lays the markers out in path order)."""

    press = 0.01  # m below the table top: a light press (the tool is soft), so markers under it count
    lead = 3  # markers ahead of the first unwiped one

    def _markers(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions of all markers, in path order, and which are still dirty."""
        wiped = set(map(id, self.raw.wiped_markers))
        dirty = np.array([id(marker) not in wiped for marker in self.raw.model.mujoco_arena.markers])
        return self.raw.sim.data.body_xpos[self._marker_ids].copy(), dirty

    def _wipe_target(self) -> np.ndarray:
        positions, dirty = self._markers()
        if not dirty.any():
            return self.arm.pos
        first = int(np.argmax(dirty))
        target = positions[min(first + self.lead, len(positions) - 1)]
        return target - [0.0, 0.0, self.press]

    def _all_wiped(self) -> bool:
        return not self._markers()[1].any()

    def waypoints(self) -> list[Waypoint]:
        model = self.raw.sim.model
        self._marker_ids = [model.body_name2id(marker.root_body) for marker in self.raw.model.mujoco_arena.markers]
        start = self._markers()[0][0] + [0.0, 0.0, 0.05]
        return [
            Waypoint(lambda: start, OPEN, tol=0.02, rot_tol=0.1, max_steps=80),
            Waypoint(self._wipe_target, OPEN, until=self._all_wiped, max_steps=10**9),
        ]


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by `angle` about unit vector `axis` (Rodrigues)."""
    skew = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * skew + (1.0 - np.cos(angle)) * skew @ skew


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector `a` to unit vector `b` (not opposite ones)."""
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis)
    if sin < 1e-9:
        return np.eye(3)
    return _axis_rotation(axis / sin, float(np.arctan2(sin, np.dot(a, b))))


class TwoArmPegInHoleExpert(ScriptedExpert):
    """Robot 1 draws the plate back and turns it to face robot 0 from above, and holds it there;
    robot 0 points the peg along the hole's axis, lines it up far then near, and pushes it through."""

    tilt = np.pi / 4  # rad the plate's normal rises from level toward robot 0 (the peg points down as much)
    plate_back = 0.1  # m robot 1 draws back: the tilted plate hangs toward robot 0
    far, near = 0.35, 0.2  # m from the hole back to the peg's centre while lining up (the peg's tip: 0.13 m less)

    def _peg(self) -> tuple[np.ndarray, np.ndarray]:
        data = self.raw.sim.data
        return data.body_xpos[self.raw.peg_body_id].copy(), data.body_xmat[self.raw.peg_body_id].reshape(3, 3).copy()

    def _hole(self) -> tuple[np.ndarray, np.ndarray]:
        """The hole's centre (as robosuite's success check takes it) and the plate's normal."""
        data = self.raw.sim.data
        pos, mat = data.body_xpos[self.raw.hole_body_id], data.body_xmat[self.raw.hole_body_id].reshape(3, 3)
        return pos + mat @ [0.1, 0.0, 0.0], mat[:, 2].copy()

    def _orientation(self) -> np.ndarray:
        return self.arm.mat  # unused: the peg arm's targets are all explicit

    def _peg_target(self, depth: float) -> dict[str, Callable[[], np.ndarray]]:
        """Eef pose putting the peg on the hole's axis, its centre `depth` m short of the plate."""

        def axis() -> np.ndarray:
            centre, normal = self._hole()
            return normal if np.dot(normal, centre - self._peg()[0]) > 0 else -normal

        def mat() -> np.ndarray:  # turned from the start, so the roll about the peg cannot drift
            return _turn(self.peg_axis, axis()) @ self.start_mat

        def pos() -> np.ndarray:
            peg_pos = self._peg()[0]
            local = self.arm.mat.T @ (peg_pos - self.arm.pos)  # fixed: the peg is welded to the hand
            return self._hole()[0] - depth * axis() - mat() @ local

        return {"pos": pos, "mat": mat}

    def _plate_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Robot 1's hand drawn back from where it started, turned so the plate faces robot 0's
        hand, its normal tilted `tilt` rad up from level: the peg then comes in from above, pointing
        down as much, which both wrists reach well inside their limits (a level peg needs robot 0's
        wrist turned half round, at its joint limit, and the arm then often stalls)."""
        hand_pos, hand_mat = self.holds[0]
        normal = self._hole()[1]
        toward = (self.arm.pos - hand_pos) * [1.0, 1.0, 0.0]
        toward /= np.linalg.norm(toward)
        yaw = _fold(np.arctan2(toward[1], toward[0]) - np.arctan2(normal[1], normal[0]), np.pi)
        side = np.cross([0.0, 0.0, 1.0], toward)
        return hand_pos - self.plate_back * toward, _axis_rotation(side, -self.tilt) @ _rot_z(yaw) @ hand_mat

    def waypoints(self) -> list[Waypoint]:
        self.peg_axis, self.start_mat = self._peg()[1][:, 2], self.arm.mat
        hold = [self._plate_pose()]

        def others() -> list[tuple[np.ndarray, np.ndarray]]:
            return hold

        # Lined up far back first: the arm backs off while the peg turns, so the peg's tip does
        # not sweep into the plate.
        return [
            Waypoint(gripper=OPEN, **self._peg_target(self.far), tol=0.03, rot_tol=0.15, max_steps=100, others=others),
            Waypoint(gripper=OPEN, **self._peg_target(self.near), tol=0.02, rot_tol=0.1, max_steps=100, others=others),
            Waypoint(gripper=OPEN, **self._peg_target(0.0), max_steps=10**9, others=others),
        ]


def _check_action_layout(env: gym.Env, raw: Any) -> None:
    """The experts drive one right arm (6 OSC_POSE dims) and at most a 1-dim gripper per robot."""
    dims = [robot.action_dim for robot in raw.robots]
    parts = [list(robot.part_controllers) for robot in raw.robots]
    one_arm = all(names in (["right"], ["right", "right_gripper"]) for names in parts)
    if not one_arm or any(d not in (ARM_DIMS, ARM_DIMS + 1) for d in dims) or env.action_space.shape != (sum(dims),):
        raise EnvSpecError(
            f"robosuite experts drive one arm ({ARM_DIMS} action dims) and at most a 1-dim gripper per robot, "
            f"not {parts} with {dims} dims (action space {env.action_space.shape})"
        )


def make_robosuite_expert(env: gym.Env) -> ScriptedExpert:
    """The scripted expert of a robosuite env: Lift, Door, NutAssemblySquare, Wipe or TwoArmPegInHole
    (its two Pandas, one arm each). Raises `EnvSpecError` for other tasks and action layouts."""
    raw = env.get_wrapper_attr("robosuite_env")
    task = type(raw).__name__
    experts = {
        "Lift": LiftExpert,
        "Door": DoorExpert,
        "NutAssemblySquare": NutAssemblySquareExpert,
        "Wipe": WipeExpert,
        "TwoArmPegInHole": TwoArmPegInHoleExpert,
    }
    if task not in experts:
        raise EnvSpecError(f"no scripted expert for robosuite:{task}; experts exist for {', '.join(experts)}")
    _check_action_layout(env, raw)
    return experts[task](env)
