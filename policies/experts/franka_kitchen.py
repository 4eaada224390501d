"""A scripted expert for the five Franka Kitchen tasks: damped-least-squares Jacobian control.

Each task is a short list of phases. A phase names a target pose of the ``end_effector``
site (a position from the current simulator state, so the desk shift of the reset is
followed, and an orientation) and a gripper command. Every step the 6-D pose error is
turned into joint velocities of the 7 arm joints with damped least squares,

    dq = J^T (J J^T + lambda^2 I)^-1 [k_p e_p ; k_r e_r],

and those into the env's action (``a = dq / (2 pi)``: the env's action is a joint velocity of
``2 pi a``), at most :data:`CART_VEL_CAP` rad/s per joint; the fingers get ``+1`` (open) or ``-1``
(close). Phases marked ``joint`` instead solve the target pose for joint positions (inverse
kinematics on a scratch copy of the state) and set every servo straight to them, which moves
each joint as fast as its servo goes (the arm's joints 1-4 are force-limited to ~0.85 rad/s).

Phases per task (``forward`` = gripper pointing along world +y at the kitchen, fingers
opening along world x; every target is read off the current state):

* ``knob1_on``: open, go (joint-space move) 8 cm in front of ``knob1_site`` with the wrist turned
  by :data:`KNOB_PRETURN`, move onto the knob, close on its bar, then turn the wrist about the
  knob axis (world +y) ahead of the knob's angle.
* ``light_on``: closed gripper 6 cm to the right (+x) of ``light_site``, then sweep left
  (-x) past the switch.
* ``sdoor_open``: open, in front of ``slide_site``, onto the handle, close, then slide
  along +x past the goal.
* ``micro_open`` and ``ldoor_open``, script ``hook`` (the default, :meth:`_hook_script`): both
  handles are vertical bars on stand-offs 11-13 cm in front of their doors. The closed fingertips go
  (joint-space move) to one side of the bar, slide in behind it and push it towards the robot along
  the door's arc about its hinge, the target kept ahead of the door's angle; no grasp. The left
  door's bar leaves the arm's reach near -0.9 rad in about half the resets, so at ~-0.42 rad the
  hand slides out past the door's free edge, reaches round it and pushes the door open from the
  inside, the target kept ahead of the door's angle.
* the same two, script ``grasp`` (kitchen-dls-v4's, tried when the hook fails): ``micro_open``: open,
  joint-space moves to ~10 cm in front of the handle and onto it, along the handle's own frame (the
  microwave stands yawed by 0.3 rad) with the gripper pointing 0.55 rad downwards (the handle sits
  below the robot base), close, then pull along the door's arc, the grasp holding by friction;
  ``ldoor_open``: grasp the handle (gripper turned 0.3 rad left and 0.16 rad up, 7 cm below the
  handle's middle), pull the door to -0.42 rad, let go, reach round the free edge and push the door
  open from the inside (:meth:`_ldoor_script`).

The suite's expert is :class:`KitchenPlanningExpert`: at each reset it simulates the task's scripts
with a fixed list of parameter variants (:func:`script_variants`: each script's defaults, then
:data:`HOOK_VARIANTS` or draws from :data:`VARIANT_RANGES`) from the episode's start state and runs
the first that succeeds; for ldoor_open, when all fail but one came near the goal, it also tries
perturbed copies of that one (:data:`N_REFINE`). The scripts fail on some resets (desk shift, arm
pose) and not others, and a variant tuned differently often solves a reset the defaults fail:
knob1_on rises from 87% to 96% (README).

The success rates these reach are in the README (below the issue's 90% bar on ldoor_open, for
reasons measured there: arm reach and the arm's joint speeds within 50 steps).

The scripted expert reads the simulator through the env's ``model``/``data`` (no noise) and
keeps only its phase counter between steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from evalkit.errors import EvalkitError, UnknownNameError

if TYPE_CHECKING:
    from evalkit.envs.base import TaskEnv

OPEN, CLOSE = 1.0, -1.0
JOINT_SPEED = np.array([0.7, 0.7, 0.7, 0.7, 1.2, 1.2, 1.2])
"""Joint speeds the servos reach (rad/s): joints 1-4 are torque-limited (87 N m against a
damping of 100 N m s), joints 5-7 less so (12 N m against 10 N m s)."""
CART_VEL_CAP = 2.0
"""Joint velocity (rad/s) that the end-effector (line) phases command at most: their gains were
tuned with this cap; the env's full range (2 pi rad/s) is used by the joint-space phases."""
LIMIT_MARGIN = 0.03
"""Joints closer than this (rad) to a limit are not driven further towards it."""
REST_POSTURE = np.array([0.16, -1.76, 1.84, -2.51, 0.36, 0.79, 1.55])
"""The kitchen keyframe's arm posture: the null-space pull keeps the elbow there."""
KNOB_PRETURN = -0.45
"""Wrist turn (rad, about +y) with which the open gripper approaches the knob: against the turn.
Chosen by measurement (success 57% with 0, 82% with -0.45 on 60 held-out reset seeds, +0.25 and
beyond worse); the fingers 8 cm apart still straddle the knob's bar (2.8 x 9.6 cm) so turned."""
FRONT = 0.12
"""Pre-grasp distance in front of a handle (m, along -y)."""
GRASP_DEPTH = 0.025
"""The ``end_effector`` site lies ~5 cm behind the fingertips: the site stops this far (m) short of
a door handle's axis, so the handle sits in the pads' outer half."""
PULL_DEPTH = 0.0
"""While pulling, the target keeps the handle this far from the site (pressing it into the grip)."""
TIP = 0.055
"""Fingertips' distance (m) beyond the ``end_effector`` site along the approach."""
KNOB_DEPTH = 0.035
"""Same for the knob's short bar, so the fingertips stop short of the oven front."""

FORWARD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
"""End-effector orientation (columns: site x, y, z in world): approach along +y, fingers along x."""


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass
class Phase:
    """One phase of a script.

    Attributes:
        target: ``(env) -> (position [3], rotation [3, 3])`` of the end effector.
        gripper: ``OPEN`` or ``CLOSE``.
        steps: Maximum steps in the phase.
        tol: The phase ends early once the position error is below this (m); 0: never.
        latch: Compute the target once, at the phase's first step, and keep it.
        speed: End-effector speed cap (m/s) in this phase; ``None``: the expert's default.
        joint: Solve the target pose for joint positions (inverse kinematics on a scratch copy
            of the state) and drive every joint straight to them, each as fast as its servo
            goes, instead of moving the end effector along a line (``False``).
        close_within: Close the gripper once the position error is below this (m); 0: never.
        stall: The phase also ends once the position error has shrunk by less than this (m) in one
            step, after more than the expert's ``stall_after`` (6) steps (a target the arm cannot
            reach ends the phase as soon as the arm has stopped getting closer, not at ``steps``;
            checked earlier, the servos' slow start ended some approaches too soon); 0: never.
        until: ``(env) -> bool``: the phase also ends once this holds (for example a door angle).
        tip: The target is for a point this far (m) beyond the ``end_effector`` site along the
            approach (the fingertips: ~0.05), not for the site itself.
        kp: Position gain (1/s) of this phase's line moves; ``None``: the expert's ``kp``.
    """

    target: Callable[[Any], tuple[np.ndarray, np.ndarray]]
    gripper: float
    steps: int
    tol: float = 0.0
    latch: bool = False
    speed: float | None = None
    joint: bool = False
    close_within: float = 0.0
    stall: float = 0.0
    until: Callable[[Any], bool] | None = None
    tip: float = 0.0
    kp: float | None = None


SCRIPTS: dict[str, tuple[str, ...]] = {
    "knob1_on": ("turn",), "light_on": ("sweep",), "sdoor_open": ("slide",),
    "ldoor_open": ("hook", "grasp"), "micro_open": ("hook", "grasp"),
}
"""Each task's scripts (:class:`KitchenScriptedExpert`'s ``script``), its default first. The doors have two:
``hook`` (the closed fingers behind the handle's bar push it along the door's arc,
:meth:`KitchenScriptedExpert._hook_script`) and ``grasp`` (the handle grasped and pulled; kitchen-dls-v4's)."""

HOOK_DOORS = {"ldoor_open": ("left_hinge_cabinet", "hinge_site1"), "micro_open": ("microwave", "microhandle_site")}
"""The hinge joint and handle site of each hooked door."""

HOOK_DEFAULTS: dict[str, dict[str, float]] = {
    "ldoor_open": dict(yaw=0.031, pitch=0.16, follow=0.0, dz=-0.165, x0=0.404, yf=0.095, y=0.095, x1=0.318,
                       lead=-0.268, speed=1.89, ftol=0.054, tol1=0.03, fsteps=26, s1=2, kp=12.675,
                       release=-0.416, beside_x=0.435, beside_y=0.023, in_x=0.403, in_y=0.065, deep_x=0.36,
                       push_lead=-0.564, push_speed=2.289, push_yaw=0.356, push_dz=-0.111, w=3, wtol=0.042),
    "micro_open": dict(yaw=-0.003, pitch=-0.337, follow=0.026, dz=0.1, x0=0.564, yf=0.117, y=0.073,
                       x1=0.458, lead=-0.345, speed=1.522, ftol=0.058, tol1=0.016, fsteps=27, s1=5,
                       kp=13.396),
}
"""The hook scripts' parameters (from random searches on reset seeds 6000-6199, README). Positions are
in the door's frame (m; origin on the hinge axis, x along the door towards its free edge, ``y`` in front of
its outer face), of the fingertips: ``x0, yf`` the joint-space approach (within ``ftol`` or ``fsteps``
steps), ``x1, y`` behind the bar (within ``tol1`` or ``s1`` steps), then the push with the target
``lead`` rad ahead of the door's angle at ``speed`` m/s and gain ``kp``; ``dz`` above the handle's middle;
the gripper turned by ``yaw`` from facing the door (plus ``follow`` x the door's angle) and pitched by
``pitch``. ``release`` (left door only): the door angle at which the hand slides out past the free edge
(``beside_x, beside_y``), round it (``in_x, -in_y``, behind the door, ``push_dz``), along its inner face
(``deep_x``) and pushes it open from the inside (``push_lead``, ``push_speed``, gripper turned by
``push_yaw``), ``w`` steps or ``wtol`` m per waypoint."""

HOOK_VARIANTS: dict[str, list[dict[str, float]]] = {
    "ldoor_open": [
        dict(yaw=0.137, pitch=0.207, dz=-0.163, x0=0.4, yf=0.093, y=0.093, x1=0.315, lead=-0.254, ftol=0.042,
             tol1=0.026, kp=13.125, release=-0.441, beside_x=0.455, beside_y=0.016, in_x=0.412, in_y=0.056,
             push_lead=-0.6, push_yaw=0.342, push_dz=-0.037, wtol=0.04),
        dict(yaw=0.114, pitch=0.345, dz=-0.164, x0=0.393, yf=0.093, y=0.091, x1=0.324, lead=-0.275, speed=1.769,
             ftol=0.063, kp=13.909, release=-0.4, beside_y=0.058, in_x=0.4, in_y=0.051, push_lead=-0.528,
             push_dz=-0.124, wtol=0.04),
    ],
    "micro_open": [
        dict(yaw=0.0, pitch=-0.58, follow=0.0, dz=0.06, x0=0.545, yf=0.121, y=0.071, x1=0.465, lead=-0.35,
             speed=1.077, ftol=0.045, tol1=0.014, kp=12.72),
    ],
}
"""Overrides of :data:`HOOK_DEFAULTS` that :class:`KitchenPlanningExpert` tries after the defaults, in
this order: each from a random search over the reset seeds that the ones before it fail (README)."""

HOOK_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "ldoor_open": dict(yaw=(0.0, 0.6), pitch=(-0.1, 0.4), dz=(-0.17, -0.10), x0=(0.36, 0.44), y=(0.06, 0.095),
                       x1=(0.30, 0.335), lead=(-0.5, -0.2), speed=(1.0, 2.0), ftol=(0.02, 0.07), tol1=(0.01, 0.03),
                       s1=(2, 6), release=(-0.75, -0.4), beside_x=(0.42, 0.5), beside_y=(0.0, 0.13),
                       in_x=(0.40, 0.45), in_y=(0.03, 0.08), deep_x=(0.30, 0.36), push_lead=(-0.6, -0.3),
                       push_speed=(1.5, 2.5), push_yaw=(0.2, 0.7), push_dz=(-0.15, 0.0), w=(2, 4),
                       wtol=(0.04, 0.09), kp=(8, 16)),
    "micro_open": dict(yaw=(-0.3, 0.5), pitch=(-0.8, -0.1), follow=(0.0, 1.0), dz=(-0.1, 0.1), x0=(0.38, 0.58),
                       y=(0.06, 0.08), yf=(0.06, 0.16), x1=(0.45, 0.50), lead=(-0.6, -0.2), speed=(1.0, 2.2),
                       ftol=(0.02, 0.08), tol1=(0.01, 0.03), s1=(2, 8), fsteps=(18, 28), kp=(8, 16)),
}
"""The ranges the hook scripts' random searches drew from (their integer entries as whole numbers);
:class:`KitchenPlanningExpert`'s refinement perturbs a hook variant within them."""


class KitchenScriptedExpert:
    """The scripted DLS controller for one kitchen task.

    Args:
        task: One of the suite's tasks.
        script: One of the task's :data:`SCRIPTS`; ``None``: its first.
        damping: DLS damping ``lambda``.
        kp: Position gain (1/s); ``None``: 14 for the door pulls, 10 otherwise.
        kr: Orientation gain (1/s).
        max_speed: Cap of the commanded end-effector speed (m/s).
    """

    name: str = "kitchen-dls-v5"

    def __init__(self, task: str, script: str | None = None, damping: float = 0.05, kp: float | None = None,
                 kr: float = 8.0, max_speed: float = 1.5):
        if task not in SCRIPTS:
            raise UnknownNameError("franka_kitchen expert task", task, tuple(SCRIPTS))
        script = SCRIPTS[task][0] if script is None else script
        if script not in SCRIPTS[task]:
            raise UnknownNameError(f"franka_kitchen {task} script", script, SCRIPTS[task])
        scripts = {
            "turn": self._knob_script,
            "sweep": self._light_script,
            "slide": self._slide_script,
            "hook": self._hook_script,
            "grasp": (self._ldoor_script if task == "ldoor_open"
                      else lambda: self._door_script("microhandle_site", "microwave", -1.25)),
        }
        import mujoco

        self._mujoco = mujoco
        self.task, self.script = task, script
        if kp is None:  # the door pulls track their moving target more stiffly
            kp = 14.0 if task in ("ldoor_open", "micro_open") else 10.0
        self.damping, self.kp, self.kr, self.max_speed = damping, kp, kr, max_speed
        # Tunables (attributes, so a sweep can set them; the scripts read them when built
        # or, for the door targets, every step).
        self.turn_lead = 1.2
        self.rot_weight = 0.3
        self.rot_weight_far = 0.25
        self.rot_near = 0.12
        self.k_posture = 0.0
        self.pull_speed = 1.2
        self.turn_frac = 0.0
        self.door_lead = -0.3
        self.door_overshoot = 0.1
        self.free_pitch = False
        self.onto_tol = 0.015
        self.front = FRONT
        self.front_tol = 0.04
        self.close_within = 0.0
        self.close_steps = 2
        self.knob_joint = True
        self.knob_preturn = KNOB_PRETURN
        self.knob_front_tol, self.knob_onto_tol = 0.035, 0.012  # the knob's approach tolerances (m)
        self.door_yaw = 0.0
        self.door_pitch = 0.0
        self.pull_joint = False
        self.grasp_depth = GRASP_DEPTH
        self.stall = 0.004
        self.stall_after = 6
        # The left door's script (_ldoor_script): grasp pose, release angle, door-frame waypoints.
        # Values from a random search (40 reset seeds) over the timings and waypoints, checked on
        # 200 held-out seeds (README).
        self.ldoor = dict(yaw=0.31, pitch=0.16, dz=-0.07, front=0.071, depth=0.025, front_tol=0.086, onto_tol=0.032,
                          release=-0.422, push_yaw=0.382, push_dz=-0.07, beside_x=0.466, beside_y=0.121,
                          in_x=0.422, in_y=0.06, deep_x=0.339, push_lead=-0.399, push_speed=1.964,
                          waypoint_steps=4, waypoint_tol=0.072)
        if task == "micro_open":
            # Found by a random search over these values (40 reset seeds), checked on held-out
            # seeds (README): the handle sits low (0.1 m below the robot base), so the gripper
            # points 0.55 rad downwards, and the joint-space moves hand over early.
            self.door_pitch, self.door_yaw = -0.55, 0.05
            self.pull_speed, self.door_lead = 1.0, -0.3
            self.front, self.front_tol, self.onto_tol = 0.095, 0.065, 0.027
            self.grasp_depth = 0.03
        # The hook scripts (_hook_script): the closed fingers slide in behind the handle's bar and
        # push it along the door's arc; the left door's hands over to a push from the inside.
        # Values from random searches on reset seeds 6000-6199, checked on held-out seeds (README).
        self.hook = dict(HOOK_DEFAULTS[task]) if task in HOOK_DEFAULTS else {}
        self._script = scripts[script]
        self._phases: list[Phase] = self._script()
        self._phase = 0
        self._t = 0
        self._latched: tuple[np.ndarray, np.ndarray] | None = None
        self._scratch: Any = None
        self._q_goal: np.ndarray | None = None
        self._last_dist = np.inf

    def set_params(self, params: dict[str, float]) -> None:
        """Set script parameters (a :func:`script_variants` entry less its ``script``) and rebuild
        the phases: entries of :attr:`hook` for the hook scripts, of :attr:`ldoor` for the left
        door's grasp script, attributes of the expert otherwise."""
        store = self._param_store()
        for key, value in params.items():
            if store is None:
                setattr(self, key, value)
            else:
                store[key] = value
        self._phases = self._script()

    def get_param(self, key: str) -> Any:
        """The current value of a script parameter, read where :meth:`set_params` writes it."""
        store = self._param_store()
        return getattr(self, key) if store is None else store[key]

    def _param_store(self) -> dict[str, Any] | None:
        """The dict that holds this script's parameters (:attr:`hook`, :attr:`ldoor`); ``None``:
        the expert's attributes."""
        if self.script == "hook":
            return self.hook
        return self.ldoor if self.task == "ldoor_open" else None

    # --- scripts -------------------------------------------------------------------------
    @staticmethod
    def _site(env: Any, name: str) -> np.ndarray:
        return np.array(env.data.site(name).xpos)

    @staticmethod
    def _qpos(env: Any, joint: str) -> float:
        m = env.model
        return float(env.data.qpos[m.jnt_qposadr[m.joint(joint).id]])

    def _knob_script(self) -> list[Phase]:
        site = "knob1_site"
        # The open gripper approaches turned by knob_preturn (KNOB_PRETURN); closing the fingers
        # squares the knob's bar between them.
        pre = _rot_y(self.knob_preturn) @ FORWARD
        front = lambda env: (self._site(env, site) + [0.0, -KNOB_DEPTH - 0.04, 0.0], pre)
        onto = lambda env: (self._site(env, site) + [0.0, -KNOB_DEPTH, 0.0], pre)

        def turn(env: Any) -> tuple[np.ndarray, np.ndarray]:
            angle = -self._qpos(env, "knob_Joint_1")  # the knob turns about -y; the wrist about +y
            return (self._site(env, site) + [0.0, -KNOB_DEPTH, 0.0],
                    _rot_y(min(angle + self.turn_lead, 1.9)) @ FORWARD)

        return [Phase(front, OPEN, 25, self.knob_front_tol, latch=True, joint=self.knob_joint, stall=self.stall),
                Phase(onto, OPEN, 4, self.knob_onto_tol),
                Phase(turn, CLOSE, 50)]

    def _light_script(self) -> list[Phase]:
        site = "light_site"
        right = lambda env: (self._site(env, site) + [0.07, -0.01, 0.0], FORWARD)
        push = lambda env: (self._site(env, site) + [-0.10, -0.01, 0.0], FORWARD)
        return [Phase(right, CLOSE, 30, 0.01), Phase(push, CLOSE, 50, latch=True)]

    def _slide_script(self) -> list[Phase]:
        site = "slide_site"
        left = lambda env: (self._site(env, site) + [-0.06, -0.03, 0.0], FORWARD)
        push = lambda env: (self._site(env, site) + [0.50, -0.03, 0.0], FORWARD)
        return [Phase(left, CLOSE, 32, 0.012), Phase(push, CLOSE, 50, latch=True)]

    def _ldoor_script(self) -> list[Phase]:
        """Pull the left door open by its handle, let go, reach round its free edge and push it
        open from the inside.

        The handle leaves the arm's reach long before the door reaches its goal (at -1.0 rad a
        grasp on it is reachable in ~3% of the reset states, README), while the door's inner face
        near its free edge stays reachable (~95%). Targets are in the door's frame (origin on the
        hinge axis, x along the door to its free edge at 0.377 m, y out of the door's front face),
        so they follow the door and the desk shift.
        """
        site, joint = "hinge_site1", "left_hinge_cabinet"
        p = self.ldoor
        grasp_rot = _rot_z(p["yaw"]) @ _rot_x(p["pitch"]) @ FORWARD
        push_rot = _rot_z(p["push_yaw"]) @ FORWARD

        def door(env: Any) -> tuple[np.ndarray, float, float]:
            anchor = np.array(env.data.xanchor[env.model.joint(joint).id])
            return anchor, self._qpos(env, joint), float(self._site(env, site)[2])

        def at_handle(env: Any, depth: float) -> tuple[np.ndarray, np.ndarray]:
            handle = self._site(env, site) + [0.0, 0.0, p["dz"]]
            return handle - depth * grasp_rot[:, 2], grasp_rot

        def pull(env: Any) -> tuple[np.ndarray, np.ndarray]:
            anchor, angle, _ = door(env)
            want = max(angle + self.door_lead, p["release"] - 0.15)
            grip = at_handle(env, p["depth"])[0]
            offset = grip - anchor
            offset[2] = 0.0
            pos = anchor + _rot_z(want - angle) @ offset
            pos[2] = grip[2]
            return pos, grasp_rot

        def in_door(x: float, y: float, ahead: float = 0.0, dz: float | None = None):
            def target(env: Any) -> tuple[np.ndarray, np.ndarray]:
                anchor, angle, z = door(env)
                tip = anchor + _rot_z(angle + ahead) @ np.array([x, -y, 0.0])
                tip[2] = z + (p["push_dz"] if dz is None else dz)
                return tip, push_rot
            return target

        released = lambda env: door(env)[1] < p["release"]
        w, tol = p["waypoint_steps"], p["waypoint_tol"]
        return [Phase(lambda env: at_handle(env, p["front"]), OPEN, 26, p["front_tol"], latch=True, joint=True),
                Phase(lambda env: at_handle(env, p["depth"]), OPEN, 6, p["onto_tol"], joint=True),
                Phase(lambda env: at_handle(env, p["depth"]), CLOSE, 2, joint=True),
                Phase(pull, CLOSE, 16, speed=self.pull_speed, until=released),
                # let go, back off and step to the right of the free edge, in front of the door
                Phase(in_door(p["beside_x"], p["beside_y"], dz=p["dz"]), OPEN, w, tol, tip=TIP),
                Phase(in_door(p["in_x"], -p["in_y"]), CLOSE, w, tol, tip=TIP),    # round the edge
                Phase(in_door(p["deep_x"], -p["in_y"]), CLOSE, w, tol, tip=TIP),  # behind the door
                Phase(in_door(p["deep_x"], -p["in_y"], ahead=p["push_lead"]), CLOSE, 50,
                      speed=p["push_speed"], tip=TIP)]                                  # push it open

    def _door_script(self, site: str, joint: str, goal: float) -> list[Phase]:
        def yaw(env: Any) -> float:
            # The handle site turns with the door (and the microwave stands yawed by 0.3 rad).
            r = env.data.site(site).xmat.reshape(3, 3)
            return float(np.arctan2(r[1, 0], r[0, 0]))

        def facing(env: Any, depth: float) -> tuple[np.ndarray, np.ndarray]:
            # Gripper facing the handle, turned by door_yaw about world z and tilted by door_pitch
            # about the fingers' axis (negative: pointing down); the site sits ``depth`` back
            # from the handle along the approach.
            rot = _rot_z(yaw(env) + self.door_yaw) @ _rot_x(self.door_pitch) @ FORWARD
            return self._site(env, site) - depth * rot[:, 2], rot

        front = lambda env: facing(env, self.front)
        onto = lambda env: facing(env, self.grasp_depth)

        def pull(env: Any) -> tuple[np.ndarray, np.ndarray]:
            m, d = env.model, env.data
            jid = m.joint(joint).id
            anchor = np.array(d.xanchor[jid])
            angle = self._qpos(env, joint)
            want = max(angle + self.door_lead, goal - self.door_overshoot)
            # The grasp point on the door (mid-pad on the handle), not the gripper: the target
            # stays tied to the door and cannot run away from it.
            grip = facing(env, PULL_DEPTH)[0]
            offset = grip - anchor
            offset[2] = 0.0
            pos = anchor + _rot_z(want - angle) @ offset
            pos[2] = grip[2]
            return pos, _rot_z(self.turn_frac * (want - angle)) @ facing(env, PULL_DEPTH)[1]

        return [Phase(front, OPEN, 25, self.front_tol, latch=True, joint=True),
                Phase(onto, OPEN, 10, self.onto_tol, joint=True, close_within=self.close_within),
                Phase(onto, CLOSE, self.close_steps, joint=True),
                Phase(pull, CLOSE, 50, joint=self.pull_joint, speed=self.pull_speed)]

    def _hook_script(self) -> list[Phase]:
        """Hook the closed fingers behind the door handle's bar and push the bar along the door's arc.

        Both door handles are vertical bars on stand-offs, 11-13 cm in front of the door; the closed
        fingertips go (joint-space move) to one side of the bar, slide in behind it and push it
        towards the robot, the target kept ``lead`` ahead of the door's angle about its hinge. No grasp
        is needed (the grasp script loses handles that the fingers reach only at the edge of the arm's
        reach) and no steps go to closing the fingers. The left door's bar leaves the arm's reach near
        -0.9 rad in about half the resets (README), so at ``release`` the hand slides out along the
        gap past the door's free edge, reaches round it and pushes the door open from the inside.
        Parameters: :data:`HOOK_DEFAULTS` (:attr:`hook`); targets in the door's frame follow the door
        and the desk shift.
        """
        h = self.hook
        joint = HOOK_DOORS[self.task][0]

        def at(x: float, y: float, ahead: float = 0.0, dz: float | None = None, yaw: float | None = None):
            def target(env: Any) -> tuple[np.ndarray, np.ndarray]:
                m, d = env.model, env.data
                jid = m.joint(joint).id
                body = m.jnt_bodyid[jid]
                anchor, frame = np.array(d.xanchor[jid]), d.xmat[body].reshape(3, 3)
                point = d.xpos[body] + frame @ np.array([x, -y, h["dz"] if dz is None else dz])
                point = anchor + _rot_z(ahead) @ (point - anchor)  # the hinge axis is world z
                angle = self._qpos(env, joint)
                closed_yaw = float(np.arctan2(frame[1, 0], frame[0, 0])) - angle
                if yaw is None:  # the hook's orientation
                    rot = _rot_z(closed_yaw + h["yaw"] + h["follow"] * angle) @ _rot_x(h["pitch"]) @ FORWARD
                else:
                    rot = _rot_z(closed_yaw + yaw) @ FORWARD
                return point, rot
            return target

        phases = [Phase(at(h["x0"], max(h["yf"], h["y"])), CLOSE, int(h["fsteps"]), h["ftol"], latch=True,
                        joint=True, tip=TIP),
                  Phase(at(h["x1"], h["y"]), CLOSE, int(h["s1"]), h["tol1"], tip=TIP, kp=h["kp"])]
        push = Phase(at(h["x1"], h["y"], ahead=h["lead"]), CLOSE, 50, speed=h["speed"], tip=TIP, kp=h["kp"])
        if "release" not in h:
            return phases + [push]
        push.until = lambda env: self._qpos(env, joint) < h["release"]
        w, tol, inside = int(h["w"]), h["wtol"], -h["in_y"]
        return phases + [
            push,
            Phase(at(h["beside_x"], h["beside_y"], yaw=h["push_yaw"]), CLOSE, w, tol, tip=TIP, kp=h["kp"]),
            Phase(at(h["in_x"], inside, dz=h["push_dz"], yaw=h["push_yaw"]), CLOSE, w, tol, tip=TIP, kp=h["kp"]),
            Phase(at(h["deep_x"], inside, dz=h["push_dz"], yaw=h["push_yaw"]), CLOSE, w, tol, tip=TIP, kp=h["kp"]),
            Phase(at(h["deep_x"], inside, ahead=h["push_lead"], dz=h["push_dz"], yaw=h["push_yaw"]), CLOSE, 50,
                  speed=h["push_speed"], tip=TIP, kp=h["kp"])]

    # --- control -------------------------------------------------------------------------
    def reset(self, env: "TaskEnv") -> None:
        """Start the script from its first phase."""
        self._phase = 0
        self._t = 0
        self._latched = None
        self._q_goal = None
        self._last_dist = np.inf

    def _rot_task(self, rot: np.ndarray, cur: np.ndarray, jacr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Orientation error (rotation vector) and its Jacobian rows.

        With :attr:`free_pitch` only the finger axis (site y) is aligned with the target's: the
        rotation about it (tilting the approach up or down) is left free, which a vertical
        handle between the pads allows and which puts high or far handles within reach.
        """
        if self.free_pitch:
            y_des, y_cur = rot[:, 1], cur[:, 1]
            proj = np.eye(3) - np.outer(y_des, y_des)
            return np.cross(y_cur, y_des), proj @ jacr
        quat, err_r = np.empty(4), np.empty(3)
        self._mujoco.mju_mat2Quat(quat, (rot @ cur.T).reshape(-1))
        self._mujoco.mju_quat2Vel(err_r, quat, 1.0)
        return err_r, jacr

    def _solve_ik(self, env: Any, pos: np.ndarray, rot: np.ndarray, iters: int = 80) -> np.ndarray:
        """Arm joint positions that put the end effector at ``(pos, rot)``, near the current ones.

        Damped least squares on a scratch ``MjData`` (the env's state is not touched), with a
        pull towards the current joint positions in the null space and the joint limits enforced.
        """
        mj, m = self._mujoco, env.model
        if self._scratch is None or self._scratch[0] is not m:
            self._scratch = (m, mj.MjData(m))
        d = self._scratch[1]
        d.qpos[:] = env.data.qpos
        q0 = env.data.qpos[:7].copy()
        lo, hi = m.jnt_range[:7, 0] + LIMIT_MARGIN, m.jnt_range[:7, 1] - LIMIT_MARGIN
        sid = m.site("end_effector").id
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        q = q0.copy()
        for _ in range(iters):
            d.qpos[:7] = q
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            err_p = pos - d.site_xpos[sid]
            mj.mj_jacSite(m, d, jacp, jacr, sid)
            err_r, jr = self._rot_task(rot, d.site_xmat[sid].reshape(3, 3), jacr[:, :7])
            if np.linalg.norm(err_p) < 5e-4 and np.linalg.norm(err_r) < 5e-3:
                break
            err = np.concatenate([err_p, 0.5 * err_r])
            free = np.ones(7)
            for _ in range(7):  # a joint at a limit that the step pushes further is taken out
                jac = np.vstack([jacp[:, :7], 0.5 * jr]) * free[None, :]
                pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-4 * np.eye(6))
                dq = pinv @ err + (np.eye(7) - pinv @ jac) @ (0.1 * (q0 - q) * free)
                blocked = ((q <= lo + 1e-6) & (dq < 0)) | ((q >= hi - 1e-6) & (dq > 0))
                if not np.any(blocked & (free > 0)):
                    break
                free[blocked] = 0.0
            step = float(np.max(np.abs(dq)))
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, lo, hi)
        return q

    def _joint_action(self, env: Any, q_goal: np.ndarray) -> np.ndarray:
        """Actions that set every arm servo's target to ``q_goal`` (plus the gravity sag)."""
        m, d = env.model, env.data
        scale = float(getattr(env, "action_scale", 2.0)) * env.dt
        kp = m.actuator_gainprm[:7, 0]
        return (q_goal - d.qpos[:7] + d.qfrc_bias[:7] / kp) / scale

    def _ik(self, env: Any, pos: np.ndarray, rot: np.ndarray, max_speed: float, kp: float
            ) -> tuple[tuple[np.ndarray, np.ndarray], float]:
        mj, m, d = self._mujoco, env.model, env.data
        sid = m.site("end_effector").id
        err_p = pos - d.site_xpos[sid]
        v = kp * err_p
        speed = float(np.linalg.norm(v))
        if speed > max_speed:
            v *= max_speed / speed
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        mj.mj_jacSite(m, d, jacp, jacr, sid)
        err_r, jacr7 = self._rot_task(rot, d.site_xmat[sid].reshape(3, 3), jacr[:, :7])
        # Task priority: position first, orientation in the null space of the position task,
        # then a pull towards the rest posture in what is left (damped least squares).
        # Joint columns are scaled by each joint's attainable speed, so the minimum-norm
        # solutions spread the motion by what each joint can do; a joint at a limit that
        # the solution would push further is taken out and the solution recomputed.
        q = d.qpos[:7]
        lo, hi = m.jnt_range[:7, 0] + LIMIT_MARGIN, m.jnt_range[:7, 1] - LIMIT_MARGIN
        free = np.ones(7)
        kr = self.kr if np.linalg.norm(err_p) < self.rot_near else self.kr * self.rot_weight_far
        lam = self.damping**2
        for _ in range(7):
            scale = JOINT_SPEED * free
            jp = jacp[:, :7] * scale[None, :]
            jr = jacr7 * scale[None, :]
            jp_pinv = jp.T @ np.linalg.inv(jp @ jp.T + lam * np.eye(3))
            x1 = jp_pinv @ v
            n1 = np.eye(7) - jp_pinv @ jp
            jr_n = jr @ n1
            jr_pinv = jr_n.T @ np.linalg.inv(jr_n @ jr_n.T + lam * np.eye(3))
            x2 = n1 @ (jr_pinv @ (kr * err_r - jr @ x1))
            n2 = n1 @ (np.eye(7) - jr_pinv @ jr_n)
            x3 = n2 @ (self.k_posture * (REST_POSTURE - q) / np.maximum(scale, 1e-9) * free)
            dq = scale * (x1 + x2 + x3)
            dq_main, dq_rest = scale * x1, scale * (x2 + x3)
            blocked = ((q <= lo) & (dq < 0)) | ((q >= hi) & (dq > 0))
            if not np.any(blocked & (free > 0)):
                break
            free[blocked] = 0.0
        return (dq_main, dq_rest), float(np.linalg.norm(err_p))

    def act(self, env: "TaskEnv") -> np.ndarray:
        """The action for ``env``'s current state, ``float32 [9]``."""
        if not hasattr(env, "model") or not hasattr(env, "data"):
            raise EvalkitError("the kitchen expert needs an env that exposes model and data")
        phase = self._phases[self._phase]
        if phase.latch:
            if self._t == 0 or self._latched is None:
                self._latched = phase.target(env)
            pos, rot = self._latched
        else:
            pos, rot = phase.target(env)
        if phase.tip:
            pos = pos - phase.tip * rot[:, 2]
        action = np.empty(9, dtype=np.float64)
        if phase.joint:
            if not phase.latch or self._t == 0 or self._q_goal is None:
                self._q_goal = self._solve_ik(env, pos, rot)
            action[:7] = self._joint_action(env, self._q_goal)
            dist = float(np.linalg.norm(pos - env.data.site("end_effector").xpos))
        else:
            dq, dist = self._ik(env, pos, rot, phase.speed or self.max_speed, phase.kp or self.kp)
            action[:7] = self._arm_action(env, dq)
        self._t += 1
        stalled = bool(phase.stall and self._t > self.stall_after and self._last_dist - dist < phase.stall)
        self._last_dist = dist
        done = phase.until is not None and phase.until(env)
        if self._phase + 1 < len(self._phases) and (self._t >= phase.steps or stalled or done
                                                     or (phase.tol and dist < phase.tol)):
            self._phase += 1
            self._t = 0
            self._last_dist = np.inf
        action[7:] = CLOSE if phase.close_within and dist < phase.close_within else phase.gripper
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def _arm_action(self, env: Any, dq: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Joint velocities -> actions, compensating the position servos' lag and gravity sag.

        The env sets the servo target ``q + 2 a dt``; a servo of gain ``kp`` and joint damping
        ``c`` moving at ``dq`` under bias forces ``b`` (gravity, Coriolis) lags its target by
        ``(c dq + b) / kp`` on average, and ``q`` itself moves on by ``dq dt / 2`` on average
        during the step, so the target is placed that much further on.
        ``dq`` is (position task, null-space rest); each part is scaled down as a whole
        (keeping its direction) to fit what is left of ``[-1, 1]``, the position part first.
        """
        m, d = env.model, env.data
        dt = env.dt
        scale = CART_VEL_CAP
        kp = m.actuator_gainprm[:7, 0]
        gain = (0.5 * dt + m.dof_damping[:7] / kp) / dt / scale
        ff = d.qfrc_bias[:7] / (kp * dt) / scale
        a = ff.copy()
        for part in dq:  # the position task first, then what the null space adds
            step = part * gain
            room = np.where(step > 0, 1.0 - a, -1.0 - a)
            with np.errstate(divide="ignore", invalid="ignore"):
                limits = np.where(np.abs(step) > 1e-12, room / step, np.inf)
            a = a + step * float(np.clip(np.min(limits), 0.0, 1.0))
        return a * (CART_VEL_CAP / float(getattr(env, "action_scale", CART_VEL_CAP)))


VARIANT_RANGES: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "knob1_on": {"turn": {"knob_preturn": (-0.6, -0.2), "turn_lead": (1.0, 1.7), "kr": (7.0, 12.0),
                          "rot_weight_far": (0.2, 0.6), "knob_onto_tol": (0.008, 0.016),
                          "knob_front_tol": (0.025, 0.06), "stall": (0.002, 0.006)}},
    "micro_open": {
        "grasp": {"door_pitch": (-0.65, -0.35), "door_yaw": (0.0, 0.5), "pull_speed": (0.8, 1.3),
                  "door_lead": (-0.45, -0.24), "turn_frac": (0.0, 0.6), "front": (0.08, 0.11),
                  "grasp_depth": (0.026, 0.032), "front_tol": (0.055, 0.075), "onto_tol": (0.02, 0.032)}},
    "ldoor_open": {
        "grasp": {"front_tol": (0.06, 0.11), "onto_tol": (0.022, 0.037), "front": (0.068, 0.09),
                  "release": (-0.45, -0.27), "waypoint_tol": (0.06, 0.08), "push_lead": (-0.58, -0.38),
                  "push_speed": (1.5, 2.3), "beside_y": (0.085, 0.13), "in_x": (0.41, 0.44),
                  "deep_x": (0.31, 0.34), "push_yaw": (0.34, 0.63)}},
}
"""Ranges (task -> script -> parameter) from which :class:`KitchenPlanningExpert` draws the variants of
the scripts other than ``hook`` (whose variants are :data:`HOOK_VARIANTS`): the ranges the scripts'
random searches covered around their defaults. Keys are entries of :attr:`KitchenScriptedExpert.ldoor`
for the left door's grasp script, attributes of the expert otherwise."""

N_VARIANTS: dict[str, dict[str, int]] = {
    "knob1_on": {"turn": 20}, "light_on": {"sweep": 1}, "sdoor_open": {"slide": 1},
    "micro_open": {"hook": 1 + len(HOOK_VARIANTS["micro_open"]), "grasp": 40},
    "ldoor_open": {"hook": 1 + len(HOOK_VARIANTS["ldoor_open"]), "grasp": 10},
}
"""Variants of each script that :class:`KitchenPlanningExpert` may simulate per episode (in this order;
each script's defaults first)."""
VARIANT_SEED = 0
"""Seed of the generator that draws each script's variants (the same list for every episode and run)."""

N_REFINE: dict[str, int] = {"knob1_on": 0, "light_on": 0, "sdoor_open": 0, "micro_open": 0, "ldoor_open": 30}
"""Perturbed copies of the closest variant that :class:`KitchenPlanningExpert` may simulate per episode
once every variant of :data:`N_VARIANTS` has failed (0: none; the tasks at or above the 90% bar are
left as they were)."""
REFINE_WIDTH = 0.08
"""Standard deviation of a refinement's perturbation of each parameter, as a fraction of its range."""
REFINE_GATE = 2.0
"""Refine only when the closest variant brought the task's goal joint within this many times the
solved tolerance (0.15 x its range) of its goal: the resets whose variants never come near the goal
(for ldoor_open, those where the fingers cannot get behind the handle, README) are not refined."""


def refine_ranges(task: str, script: str) -> dict[str, tuple[float, float]]:
    """The ranges within which a refinement perturbs ``script``'s parameters: :data:`HOOK_RANGES` for
    the hook scripts, :data:`VARIANT_RANGES` otherwise."""
    if script == "hook":
        return HOOK_RANGES.get(task, {})
    return VARIANT_RANGES.get(task, {}).get(script, {})


def script_variants(task: str, n: int | None = None, seed: int = VARIANT_SEED) -> list[dict[str, Any]]:
    """Each of the task's scripts in turn (:data:`N_VARIANTS`): its defaults (``{"script": name}``),
    then its :data:`HOOK_VARIANTS` (``hook``) or parameter sets drawn uniformly from its
    :data:`VARIANT_RANGES` by a generator seeded with ``seed``; the first ``n`` of that list
    (``None``: all)."""
    if task not in N_VARIANTS:
        raise UnknownNameError("franka_kitchen expert task", task, tuple(N_VARIANTS))
    if n is not None and int(n) < 1:
        raise EvalkitError(f"franka_kitchen planning expert: need at least 1 variant, got {n}")
    variants: list[dict[str, Any]] = []
    for script, count in N_VARIANTS[task].items():
        if script == "hook":
            variants += [{"script": script, **kw} for kw in [{}, *HOOK_VARIANTS[task]][:count]]
            continue
        ranges = VARIANT_RANGES.get(task, {}).get(script, {})
        if count > 1 and not ranges:
            raise EvalkitError(f"franka_kitchen planning expert: {task}'s {script} script has no variant ranges")
        rng = np.random.default_rng(seed)
        variants.append({"script": script})
        variants += [{"script": script, **{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()}}
                     for _ in range(count - 1)]
    return variants if n is None else variants[:int(n)]


class KitchenPlanningExpert:
    """Plans each episode by simulating script variants from its start state.

    At :meth:`reset` the expert saves the env's simulator state, runs the scripted controller
    (:class:`KitchenScriptedExpert`) with each parameter set of :func:`script_variants` for the
    whole episode on the env itself, restoring the saved state after each, and keeps the first
    variant whose episode succeeds (solved on more than 5 steps). If none does, it refines: up to
    :data:`N_REFINE` times it perturbs the parameters of the variant that came closest (most solved
    steps, then the smallest error of the task's goal joint; later the closest perturbed copy so far)
    within :func:`refine_ranges` (each by a normal step of :data:`REFINE_WIDTH` x its range;
    whole-number parameters are kept) and simulates that, until one succeeds; only when the closest
    variant came within :data:`REFINE_GATE` x the solved tolerance of the goal. Otherwise it keeps
    the closest variant. :meth:`act` then runs the chosen
    parameters' controller, which repeats the simulated episode exactly (the env's transition
    depends on the restored MuJoCo state only). The scripts' failures depend on the reset (desk
    shift, arm pose) more than on chance, so a variant tuned differently often solves a reset the
    defaults fail. The refinement's generator is seeded with :data:`VARIANT_SEED` at every reset,
    so the same start state always gets the same plan.

    Args:
        task: One of the suite's tasks.
        n_variants: Variants to try at most; ``None``: :data:`N_VARIANTS` for the task.
        n_refine: Refinements to try at most; ``None``: :data:`N_REFINE` for the task.
    """

    name: str = "kitchen-dls-v5-plan2"
    """v5: the doors' hook scripts, tried before v4's grasp scripts (plan2 of v4: the knob variants'
    approach tolerances take effect); plan2 of v5: the refinement of the closest variant."""

    def __init__(self, task: str, n_variants: int | None = None, n_refine: int | None = None):
        from evalkit.envs.franka_kitchen import HORIZON, SOLVED_STEPS_TO_SUCCEED

        self.task = task
        self.variants = script_variants(task, n_variants)
        self.n_refine = N_REFINE.get(task, 0) if n_refine is None else int(n_refine)
        self._horizon, self._need = HORIZON, SOLVED_STEPS_TO_SUCCEED
        self.plan: dict[str, Any] = dict(self.variants[0])
        """The parameters the current episode runs (``script`` and its overrides)."""
        self._expert = self._make(self.plan)
        self.chosen: int = 0
        """Index (in :attr:`variants`) of the variant the current episode runs, or of the variant
        that its refinement perturbed."""
        self.refined: int | None = None
        """Which refinement (0-based) the current episode runs; ``None``: a variant as listed."""
        self.planned_solved_steps: int = 0
        """Solved steps of the chosen parameters' simulated episode."""

    def _make(self, plan: dict[str, Any]) -> KitchenScriptedExpert:
        params = dict(plan)
        ex = KitchenScriptedExpert(self.task, script=params.pop("script"))
        ex.set_params(params)
        return ex

    def _simulate(self, env: "TaskEnv", start: np.ndarray, plan: dict[str, Any]) -> tuple[int, float]:
        """Solved steps and the smallest goal-joint error (in solved tolerances) of ``plan``'s
        episode from ``start``; the env is put back to ``start``."""
        ex = self._make(plan)
        ex.reset(env)
        solved, closest = 0, np.inf
        try:
            for _ in range(self._horizon):
                result = env.step(ex.act(env))
                solved += bool(result.success)
                closest = min(closest, float(result.info["goal_error"]))
        finally:
            env.set_state(start)
        return solved, closest / env.goal_tolerance

    def _perturbed(self, plan: dict[str, Any], defaults: KitchenScriptedExpert,
                   rng: np.random.Generator) -> dict[str, Any]:
        """``plan`` with each parameter of its script's refinement ranges perturbed (``defaults``:
        an expert of that script with its default parameters, for those ``plan`` leaves out)."""
        out = dict(plan)
        for key, (lo, hi) in refine_ranges(self.task, plan["script"]).items():
            value = plan[key] if key in plan else defaults.get_param(key)
            if isinstance(value, (int, np.integer)):
                continue
            out[key] = float(np.clip(value + rng.normal(0.0, REFINE_WIDTH * (hi - lo)), lo, hi))
        return out

    def reset(self, env: "TaskEnv") -> None:
        """Simulate the variants (and refinements) from ``env``'s current (start) state and pick one."""
        start = env.get_state()
        self.refined = None
        scores: list[tuple[int, float]] = []  # (solved steps, closest) of each variant simulated
        for plan in self.variants:
            scores.append(self._simulate(env, start, plan))
            if scores[-1][0] > self._need:
                break
        self.chosen = max(range(len(scores)), key=lambda i: (scores[i][0], -scores[i][1]))  # the first best
        (solved, closest), self.plan = scores[self.chosen], dict(self.variants[self.chosen])
        if solved <= self._need and self.n_refine > 0 and closest < REFINE_GATE:
            rng = np.random.default_rng(VARIANT_SEED)
            centre, score = self.plan, (solved, -closest)
            defaults = KitchenScriptedExpert(self.task, script=self.plan["script"])
            for k in range(self.n_refine):
                plan = self._perturbed(centre, defaults, rng)
                trial, near = self._simulate(env, start, plan)
                if trial > self._need:
                    self.plan, self.refined, solved = plan, k, trial
                    break
                if (trial, -near) > score:
                    centre, score = plan, (trial, -near)
        self.planned_solved_steps = solved
        self._expert = self._make(self.plan)
        self._expert.reset(env)

    def act(self, env: "TaskEnv") -> np.ndarray:
        """The chosen parameters' action, ``float32 [9]``."""
        return self._expert.act(env)


REACH_TOLERANCE = 0.005
""":func:`hook_reach_error` below this (m): some arm configuration puts the fingertips there."""


def hook_reach_error(env: "TaskEnv", task: str = "ldoor_open", heights: int = 9, starts: int = 6,
                     seed: int = 0) -> float:
    """How close (m) the fingertips can get to the hook's point behind the door handle's bar.

    The point is where :meth:`KitchenScriptedExpert._hook_script` slides the fingertips in behind the
    bar (``x1, y`` of :data:`HOOK_DEFAULTS`, in the door's frame as the door is now), at ``heights``
    heights spread over the bar's length (read off the model: the cylinder or capsule at the handle's
    site; ``task`` is ldoor_open or micro_open, the hooked doors of :data:`HOOK_DOORS`). For
    each height, position-only inverse kinematics of the fingertip point (:data:`TIP` beyond the
    ``end_effector`` site; any orientation, collisions ignored, the joint limits kept) runs from the
    current posture and from ``starts - 1`` random ones. Returns the smallest distance left over all
    heights and starts. Below :data:`REACH_TOLERANCE`, some arm configuration puts the fingertips
    behind the bar; above it, no strategy that starts behind the bar (hook or grasp) can work from
    here. This is the README's reach measure for ldoor_open (at the start of each episode). The env's
    state is not touched.
    """
    import mujoco

    m, live = env.model, env.data
    joint, site = HOOK_DOORS[task]
    h = HOOK_DEFAULTS[task]
    jid = m.joint(joint).id
    body = m.jnt_bodyid[jid]
    frame, origin = live.xmat[body].reshape(3, 3), np.array(live.xpos[body])
    handle = frame.T @ (live.site(site).xpos - origin)
    rods = (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE)
    bars = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body and m.geom_type[g] in rods]
    bar = min(bars, key=lambda g: float(np.linalg.norm(frame.T @ (live.geom_xpos[g] - origin) - handle)))
    half = float(m.geom_size[bar][1])
    targets = [origin + frame @ np.array([h["x1"], -h["y"], handle[2] + z])
               for z in np.linspace(-half, half, heights)]
    d = mujoco.MjData(m)
    d.qpos[:] = live.qpos
    sid = m.site("end_effector").id
    lo, hi = m.jnt_range[:7, 0], m.jnt_range[:7, 1]
    rng = np.random.default_rng(seed)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    best = np.inf
    for target in targets:
        for s in range(starts):
            q = live.qpos[:7].copy() if s == 0 else rng.uniform(lo, hi)
            for _ in range(100):
                d.qpos[:7] = q
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                axis = d.site_xmat[sid].reshape(3, 3)[:, 2]
                err = target - (d.site_xpos[sid] + TIP * axis)
                if np.linalg.norm(err) < 1e-3:
                    break
                mujoco.mj_jacSite(m, d, jacp, jacr, sid)
                jac = jacp[:, :7] + np.cross(jacr[:, :7].T, TIP * axis).T  # the fingertip point's Jacobian
                dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-3 * np.eye(3), err)
                q = np.clip(q + np.clip(dq, -0.2, 0.2), lo, hi)
            best = min(best, float(np.linalg.norm(err)))
            if best < REACH_TOLERANCE:
                return best
    return best
