"""Scripted, closed-loop experts for Lift, PickPlaceCan and NutAssemblySquare.

Each expert is a small state machine over named phases (approach, descend, grasp, ...). Every
step it reads the simulator (privileged state: object poses, the peg, the target bin), updates
its phase from that state, and returns an OSC_POSE delta action that servoes the grip site
towards the phase's target. Because transitions and targets are recomputed from the state each
step, the expert recovers from whatever an operator did to the commanded actions: a drop or a
missed grasp sends it back to ``approach``, a nut that lands on the peg's top sends it back to
``align``. That is what lets perturbed demos still succeed.

Action layout (robosuite 1.5 BASIC / OSC_POSE, delta, base frame = world orientation here):
``a[:3]`` position (1.0 ~ 1 cm/step steady speed), ``a[3:6]`` axis-angle rotation (1.0 ~
0.09 rad/step), ``a[6]`` gripper (-1 open, +1 close).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from s2i_eval.sim import env as E

#: Position gain (action units per metre of error) and rotation gain (per radian).
POS_GAIN = 15.0
ROT_GAIN = 3.0
OPEN, CLOSE = -1.0, 1.0


@dataclass(frozen=True)
class ExpertCommand:
    """What the expert wants this step.

    Attributes:
        action: (7,) float action in [-1, 1].
        target: (3,) world position the grip site is being steered to (operators use it to place
            detours and overshoots relative to the intended motion).
        phase: index into the expert's ``phases``.
    """

    action: np.ndarray
    target: np.ndarray
    phase: int


def servo(
    pos: np.ndarray,
    mat: np.ndarray,
    target: np.ndarray,
    target_mat: np.ndarray,
    gripper: float,
    max_speed: float = 1.0,
    z_speed: float | None = None,
) -> np.ndarray:
    """(7,) proportional action steering the grip site at ``pos``/``mat`` to ``target``/``target_mat``.

    The position part is scaled as a vector (not clipped per axis) so the motion stays on the
    straight line to the target, as a careful operator would move. With ``z_speed`` the vertical
    part is limited on its own, so that a long descent does not starve a horizontal correction.
    """
    a = np.zeros(7)
    dp = POS_GAIN * (np.asarray(target) - pos)
    if z_speed is not None:
        dp[2] = np.clip(dp[2], -z_speed, z_speed)
        n = np.linalg.norm(dp[:2])
        if n > max_speed:
            dp[:2] *= max_speed / n
    else:
        n = np.linalg.norm(dp)
        if n > max_speed:
            dp *= max_speed / n
    a[:3] = dp
    a[3:6] = np.clip(ROT_GAIN * E.rotation_error(target_mat, mat), -1.0, 1.0)
    a[6] = gripper
    return a


class ScriptedExpert(abc.ABC):
    """A phase machine over the environment ``env``. Call :meth:`reset` after each ``env.reset``."""

    phases: ClassVar[tuple[str, ...]] = ()
    #: Phases in which the operator model may not perturb (short, discrete gripper events).
    protected: ClassVar[frozenset[str]] = frozenset({"grasp", "release"})
    #: Phases where the motion is close to objects, so perturbations are scaled down.
    delicate: ClassVar[frozenset[str]] = frozenset({"descend", "lower"})
    #: The episode may end (on task success) only from this phase on, so that demos finish the
    #: task the way an operator would (Square's success already holds while the nut is held).
    final_phase: ClassVar[str] = ""
    grasp_steps: ClassVar[int] = 10
    release_steps: ClassVar[int] = 8

    def __init__(self, env: Any) -> None:
        self.env = env
        self.phase = 0
        self.steps_in_phase = 0
        self.regressions = 0

    @property
    def phase_name(self) -> str:
        return self.phases[self.phase]

    @property
    def in_final_phase(self) -> bool:
        return self.phase >= self.phases.index(self.final_phase)

    def reset(self) -> None:
        self.phase = 0
        self.steps_in_phase = 0
        self.regressions = 0
        self._on_reset()

    def _on_reset(self) -> None:
        """Resolve per-episode ids and choices (object ids change on a hard reset)."""

    def _goto(self, name: str) -> None:
        new = self.phases.index(name)
        if new < self.phase:
            self.regressions += 1
        self.phase = new
        self.steps_in_phase = 0

    def act(self) -> ExpertCommand:
        """Update the phase from the current state and return this step's command."""
        before = self.phase
        self._transition()
        if self.phase == before:
            self.steps_in_phase += 1
        action, target = self._control()
        return ExpertCommand(np.clip(action, -1.0, 1.0), np.asarray(target, dtype=float), self.phase)

    def _released(self) -> bool:
        """The fingers have opened (or tried long enough): ``release_steps`` then >= 6 cm apart."""
        opened = E.gripper_opening(self.env) > 0.06
        return self.steps_in_phase >= self.release_steps and (opened or self.steps_in_phase >= 3 * self.release_steps)

    def miss_offset(self, rng: np.random.Generator) -> np.ndarray:
        """(3,) offset from the grasp target at which closing the gripper grasps nothing.

        Default: 4-5 cm sideways along the site's y axis (perpendicular to the closing axis, so
        the fingers pass beside the object) and 1 cm higher.
        """
        side = E.eef_mat(self.env)[:, 1] * rng.choice([-1.0, 1.0]) * rng.uniform(0.045, 0.055)
        side[2] = 0.0
        return side + np.array([0.0, 0.0, 0.01])

    @abc.abstractmethod
    def _transition(self) -> None:
        """Move to another phase if the state says so (at most a couple of hops per step)."""

    @abc.abstractmethod
    def _control(self) -> tuple[np.ndarray, np.ndarray]:
        """(7,) action and (3,) target for the current phase."""


def _best_yaw(current: float, candidates: np.ndarray) -> float:
    """The candidate yaw (rad) reached from ``current`` by the smallest rotation."""
    d = E.wrap_angle(np.asarray(candidates) - current)
    return float(current + d[int(np.argmin(np.abs(d)))])


class LiftExpert(ScriptedExpert):
    """Lift: hover above the cube with the fingers square to a face, descend, close, lift."""

    phases = ("approach", "descend", "grasp", "lift")
    final_phase = "lift"
    hover = 0.07
    lift_height = 0.25

    def _on_reset(self) -> None:
        self.cube_id = self.env.cube_body_id
        self.table_z = float(self.env.model.mujoco_arena.table_offset[2])

    def _yaw_target(self) -> float:
        cube = E.body_yaw(self.env, self.cube_id)
        return _best_yaw(E.closing_yaw(E.eef_mat(self.env)), cube + np.arange(4) * np.pi / 2)

    def _transition(self) -> None:
        env = self.env
        p, cube = E.eef_pos(env), E.body_pos(env, self.cube_id)
        xy = np.linalg.norm(p[:2] - cube[:2])
        name = self.phase_name
        if name == "approach":
            yaw_err = abs(E.wrap_angle(self._yaw_target() - E.closing_yaw(E.eef_mat(env))))
            if xy < 0.012 and abs(p[2] - cube[2] - self.hover) < 0.025 and yaw_err < 0.08:
                self._goto("descend")
        elif name == "descend":
            if xy > 0.025:
                self._goto("approach")
            elif abs(p[2] - cube[2]) < 0.008 and xy < 0.01:
                self._goto("grasp")
        elif name == "grasp":
            if self.steps_in_phase >= self.grasp_steps:
                self._goto("lift")
        elif name == "lift":
            # Lost the cube (or never had it): open and start over.
            if np.linalg.norm(p - cube) > 0.03:
                self._goto("approach")

    def _control(self) -> tuple[np.ndarray, np.ndarray]:
        env = self.env
        p, m, cube = E.eef_pos(env), E.eef_mat(env), E.body_pos(env, self.cube_id)
        name = self.phase_name
        rot = E.grip_down_matrix(self._yaw_target()) if name in ("approach", "descend") else E.grip_down_matrix(E.closing_yaw(m))
        if name == "approach":
            # Open first: a half-closed gripper (its reset state) can land on the cube.
            target = cube + [0.0, 0.0, self.hover]
            return servo(p, m, target, rot, OPEN), target
        if name == "descend":
            target = cube.copy()
            return servo(p, m, target, rot, OPEN, max_speed=0.6), target
        if name == "grasp":
            return servo(p, m, p, rot, CLOSE), p
        target = np.array([p[0], p[1], self.table_z + self.lift_height])
        return servo(p, m, target, rot, CLOSE, max_speed=0.8), target


class CanExpert(ScriptedExpert):
    """PickPlaceCan: grasp the can from above, carry it over its bin, lower, release, retreat.

    Success needs the grip site more than ~4 cm from the can, hence the retreat.
    """

    phases = ("approach", "descend", "grasp", "lift", "transport", "lower", "release", "retreat")
    final_phase = "retreat"
    hover = 0.08

    def _on_reset(self) -> None:
        env = self.env
        self.can_id = env.obj_body_id[env.obj_to_use] if hasattr(env, "obj_to_use") else env.obj_body_id["Can"]
        self.goal = self._bin_goal()
        self.carry_z = float(env.bin2_pos[2]) + 0.18
        self.yaw = E.closing_yaw(E.eef_mat(env))

    def _transition(self) -> None:
        env = self.env
        p, can = E.eef_pos(env), E.body_pos(env, self.can_id)
        xy = np.linalg.norm(p[:2] - can[:2])
        held = np.linalg.norm(p - can) < 0.035
        name = self.phase_name
        if name == "approach":
            if xy < 0.012 and abs(p[2] - can[2] - self.hover) < 0.025:
                self._goto("descend")
        elif name == "descend":
            if xy > 0.025:
                self._goto("approach")
            elif abs(p[2] - can[2]) < 0.01 and xy < 0.012:
                self._goto("grasp")
        elif name == "grasp":
            if self.steps_in_phase >= self.grasp_steps:
                self._goto("lift")
        elif name in ("lift", "transport", "lower"):
            if not held:
                self._goto("approach")
            elif name == "lift" and p[2] > self.carry_z - 0.04:
                self._goto("transport")
            elif name == "transport" and np.linalg.norm(p[:2] - self.goal[:2]) < 0.02:
                self._goto("lower")
            elif name == "lower" and p[2] < self.goal[2] + 0.15:
                self._goto("release")
        elif name == "release":
            if self._released():
                self._goto("retreat")
        elif name == "retreat":
            # The can fell outside its bin (or bounced out): pick it up again.
            if E.task_success(env) is False and np.linalg.norm(p - can) > 0.12 and not self._can_in_bin(can):
                self._goto("approach")

    def _bin_goal(self) -> np.ndarray:
        """(3,) drop point inside the can's bin, 30% in from the corner nearest the robot.

        The bin's centre (``target_bin_placements``) lies at the edge of the Panda's reach at
        carrying height, so the expert drops closer; robosuite's success only needs the can's
        centre inside the bin's footprint.
        """
        env = self.env
        bid = env.object_id
        lo = np.array(env.bin2_pos[:2], dtype=float)
        size = np.array(env.bin_size[:2], dtype=float) / 2
        if bid in (0, 2):
            lo[0] -= size[0]
        if bid < 2:
            lo[1] -= size[1]
        return np.r_[lo + 0.3 * size, float(env.bin2_pos[2])]

    def _can_in_bin(self, can: np.ndarray) -> bool:
        return not self.env.not_in_bin(can, self.env.object_id)

    def _control(self) -> tuple[np.ndarray, np.ndarray]:
        env = self.env
        p, m, can = E.eef_pos(env), E.eef_mat(env), E.body_pos(env, self.can_id)
        rot = E.grip_down_matrix(self.yaw)
        name = self.phase_name
        if name == "approach":
            # Go up before travelling when low: the can sits in a bin with walls.
            target = can + [0.0, 0.0, self.hover]
            if p[2] < can[2] + 0.05 and np.linalg.norm(p[:2] - can[:2]) > 0.03:
                target = np.array([p[0], p[1], can[2] + self.hover])
            return servo(p, m, target, rot, OPEN), target
        if name == "descend":
            target = can.copy()
            return servo(p, m, target, rot, OPEN, max_speed=0.6), target
        if name == "grasp":
            return servo(p, m, p, rot, CLOSE), p
        if name == "lift":
            target = np.array([p[0], p[1], self.carry_z])
            return servo(p, m, target, rot, CLOSE, max_speed=0.8), target
        if name == "transport":
            target = np.array([self.goal[0], self.goal[1], self.carry_z])
            return servo(p, m, target, rot, CLOSE), target
        if name == "lower":
            target = np.array([self.goal[0], self.goal[1], self.goal[2] + 0.12])
            return servo(p, m, target, rot, CLOSE, max_speed=0.5), target
        if name == "release":
            return servo(p, m, p, rot, OPEN), p
        target = np.array([p[0], p[1], self.carry_z])
        return servo(p, m, target, rot, OPEN, max_speed=0.6), target


class SquareExpert(ScriptedExpert):
    """NutAssemblySquare: grasp the nut's handle, lift above the peg, align, lower over it, release.

    The fingers close across the handle (closing axis along the nut's local y). In ``align`` the
    site is servoed so the *nut's* centre (not the grip site) lies over the peg and the nut's yaw
    is a multiple of 90 deg (the square hole leaves ~7 mm of clearance per side when square to the
    peg, well under a millimetre when not). Which side of the handle to grasp and which of the
    four square yaws to place at are planned once per grasp (:meth:`_plan`): the wrist joint's
    range and the arm's reach rule some combinations out on some start states.
    """

    phases = ("approach", "descend", "grasp", "lift", "align", "lower", "release", "retreat")
    final_phase = "retreat"
    hover = 0.07
    carry_z = 1.0  # peg top is at 0.95; the nut is 2 cm thick and held at its centre height
    delicate = frozenset({"descend", "lower", "align"})

    def _on_reset(self) -> None:
        env = self.env
        nut = env.nuts[env.nut_id]
        self.nut_id = env.obj_body_id[nut.name]
        self.handle_site = env.sim.model.site_name2id(nut.important_sites["handle"])
        self.peg_id = env.peg1_body_id if env.nut_id == 0 else env.peg2_body_id
        self.table_z = float(env.table_offset[2])
        self.grasp_offset: int | None = None  # 0 or 1: which of the two handle grasps
        self.place_yaw = 0.0  # planned yaw of the nut on the peg (a multiple of 90 deg)
        self._stuck = 0  # consecutive steps the nut has not moved down while resting high
        self._last_z = 0.0

    def _handle(self) -> np.ndarray:
        return np.array(self.env.sim.data.site_xpos[self.handle_site])

    def _nut_yaw(self) -> float:
        return E.body_yaw(self.env, self.nut_id)

    def _plan(self) -> None:
        """Choose the handle grasp (2 sides) and the nut's final yaw (a multiple of 90 deg).

        Costs: the Panda's last joint must stay inside its +-2.9 rad range through the grasp
        and the alignment (it turns ~1.2 rad per rad of site yaw, opposite in sign); the handle
        should not point away from the robot at the peg (the grip would be ~0.85 m from the
        base, beyond the arm's reach at carrying height); then the least total rotation.
        """
        nut_yaw = self._nut_yaw()
        current = E.closing_yaw(E.eef_mat(self.env))
        q7 = float(self.env.sim.data.qpos[self.env.robots[0]._ref_joint_pos_indexes[-1]])
        best, best_cost = (0, 0.0), np.inf
        for side in (0, 1):
            d_grasp = float(E.wrap_angle(nut_yaw + np.pi / 2 + side * np.pi - current))
            for k in (-1, 0, 1):
                d_place = float(E.wrap_angle(-nut_yaw, np.pi / 2)) + k * np.pi / 2
                q_mid, q_end = q7 - 1.2 * d_grasp, q7 - 1.2 * (d_grasp + d_place)
                handle_yaw = nut_yaw + d_place
                cost = 10.0 * max(0.0, max(abs(q_mid), abs(q_end)) - 2.5)
                cost += (1.0 + np.cos(handle_yaw))  # 0 towards the robot, 1 sideways, 2 away
                cost += 0.3 * (abs(d_grasp) + abs(d_place))
                if cost < best_cost:
                    best, best_cost = (side, nut_yaw + d_place), cost
        self.grasp_offset, self.place_yaw = best

    def _grasp_yaw(self) -> float:
        if self.grasp_offset is None:
            self._plan()
        base = self._nut_yaw() + np.pi / 2 + self.grasp_offset * np.pi
        current = E.closing_yaw(E.eef_mat(self.env))
        return float(current + E.wrap_angle(base - current))

    def _place_error(self) -> float:
        """Rotation (rad) still needed to bring the held nut to its planned yaw."""
        return float(E.wrap_angle(self.place_yaw - self._nut_yaw()))

    def _align_yaw(self) -> float:
        """Site yaw that brings the held nut to its planned yaw."""
        return E.closing_yaw(E.eef_mat(self.env)) + self._place_error()

    def miss_offset(self, rng: np.random.Generator) -> np.ndarray:
        """Too high (the handle is 2 cm thick) and 1 cm further out along the handle: air."""
        outward = self._handle() - E.body_pos(self.env, self.nut_id)
        outward[2] = 0.0
        outward /= max(np.linalg.norm(outward), 1e-9)
        return outward * 0.01 + np.array([0.0, 0.0, rng.uniform(0.035, 0.045)])

    def _held(self, p: np.ndarray) -> bool:
        return bool(np.linalg.norm(p - self._handle()) < 0.03)

    def _transition(self) -> None:
        env = self.env
        p, h = E.eef_pos(env), self._handle()
        nut, peg = E.body_pos(env, self.nut_id), E.body_pos(env, self.peg_id)
        xy = np.linalg.norm(p[:2] - h[:2])
        held = self._held(p)
        name = self.phase_name
        if name == "approach":
            yaw_err = abs(E.wrap_angle(self._grasp_yaw() - E.closing_yaw(E.eef_mat(env))))
            if xy < 0.01 and abs(p[2] - h[2] - self.hover) < 0.025 and yaw_err < 0.06:
                self._goto("descend")
        elif name == "descend":
            if xy > 0.02:
                self._goto("approach")
            elif abs(p[2] - h[2]) < 0.008 and xy < 0.008:
                self._goto("grasp")
        elif name == "grasp":
            if self.steps_in_phase >= self.grasp_steps:
                self._goto("lift")
        elif name in ("lift", "align", "lower"):
            off = np.linalg.norm(nut[:2] - peg[:2])
            yaw_err = abs(self._place_error())
            if not held:
                self.grasp_offset = None
                self._goto("approach")
            elif name == "lift" and nut[2] > self.carry_z - 0.02:
                self._goto("align")
            elif name == "align" and off < 0.004 and yaw_err < 0.04 and nut[2] > self.carry_z - 0.03:
                self._goto("lower")
            elif name == "lower":
                if nut[2] < self.table_z + 0.03:
                    self._goto("release")
                elif off > 0.012 and nut[2] > 0.96:
                    # Drifted off the peg while still above its top: realign.
                    self._goto("align")
                else:
                    # Resting on the peg's top (missed the hole): lift and realign.
                    self._stuck = self._stuck + 1 if nut[2] < 0.975 and abs(p[2] - self._last_z) < 5e-4 else 0
                    if self._stuck > 8:
                        self._stuck = 0
                        self._goto("lift")
            self._last_z = p[2]
        elif name == "release":
            if self._released():
                self._goto("retreat")
        elif name == "retreat":
            if held and nut[2] > self.table_z + 0.04:
                # The nut came up with the fingers (jammed against the peg): let go again.
                self._goto("release")
            elif not self.env.on_peg(nut, self.env.nut_id) and np.linalg.norm(p - h) > 0.1:
                self.grasp_offset = None
                self._goto("approach")

    def _control(self) -> tuple[np.ndarray, np.ndarray]:
        env = self.env
        p, m, h = E.eef_pos(env), E.eef_mat(env), self._handle()
        nut, peg = E.body_pos(env, self.nut_id), E.body_pos(env, self.peg_id)
        name = self.phase_name
        if name == "approach":
            rot = E.grip_down_matrix(self._grasp_yaw())
            target = h + [0.0, 0.0, self.hover]
            if p[2] < h[2] + 0.04 and np.linalg.norm(p[:2] - h[:2]) > 0.03:
                target = np.array([p[0], p[1], h[2] + self.hover])  # clear the peg/nut first
            return servo(p, m, target, rot, OPEN), target
        if name == "descend":
            return servo(p, m, h, E.grip_down_matrix(self._grasp_yaw()), OPEN, max_speed=0.5), h
        hold = E.grip_down_matrix(E.closing_yaw(m))
        if name == "grasp":
            return servo(p, m, p, hold, CLOSE), p
        if name == "lift":
            target = np.array([p[0], p[1], p[2] + (self.carry_z - nut[2])])
            return servo(p, m, target, hold, CLOSE, max_speed=0.7), target
        if name in ("align", "lower"):
            # Steer the nut's centre, which sits 5.4 cm from the grip, over the peg.
            shift = np.r_[peg[:2] - nut[:2], 0.0]
            z = p[2] + (self.carry_z - nut[2]) if name == "align" else p[2] + (self.table_z - 0.01 - nut[2])
            target = p + shift
            target[2] = z
            rot = E.grip_down_matrix(self._align_yaw())
            if name == "align":
                return servo(p, m, target, rot, CLOSE, max_speed=0.8), target
            return servo(p, m, target, rot, CLOSE, max_speed=0.6, z_speed=0.3), target
        if name == "release":
            return servo(p, m, p, hold, OPEN), p
        target = np.array([p[0], p[1], self.carry_z + 0.08])
        return servo(p, m, target, hold, OPEN, max_speed=0.6), target


EXPERTS: dict[str, type[ScriptedExpert]] = {"lift": LiftExpert, "can": CanExpert, "square": SquareExpert}


def make_expert(task: str, env: Any) -> ScriptedExpert:
    """The scripted expert for ``task`` driving ``env``."""
    E.task_spec(task)
    return EXPERTS[task](env)
