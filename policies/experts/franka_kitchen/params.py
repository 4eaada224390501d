"""The kitchen scripts' constants and parameter tables: geometry and servo facts, the scripts of each
task, the scripted expert's default tunables (:class:`ControllerParams`, :class:`KnobParams`,
:class:`DoorGraspParams`, :data:`LDOOR_GRASP_DEFAULTS`), the hook scripts' defaults, variants and search
ranges, and the planner's variant counts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


SCRIPTS: dict[str, tuple[str, ...]] = {
    "knob1_on": ("turn",), "light_on": ("sweep",), "sdoor_open": ("slide",),
    "ldoor_open": ("hook", "grasp"), "micro_open": ("hook", "grasp"),
}
"""Each task's scripts (:class:`KitchenScriptedExpert`'s ``script``), its default first. The doors have two:
``hook`` (the closed fingers behind the handle's bar push it along the door's arc,
:meth:`KitchenScriptedExpert._hook_script`) and ``grasp`` (the handle grasped and pulled; kitchen-dls-v4's)."""


@dataclass(frozen=True)
class ControllerParams:
    """The DLS controller's gains and limits (:class:`KitchenScriptedExpert`'s ``controller``).

    Attributes:
        damping: DLS damping ``lambda``.
        kp: Position gain (1/s) of the line moves (a phase's own ``kp`` overrides it).
        kr: Orientation gain (1/s) within :attr:`rot_near` of the target.
        max_speed: Cap of the commanded end-effector speed (m/s; a phase's own ``speed`` overrides it).
        rot_weight: Not read by the controller.
        rot_weight_far: Fraction of :attr:`kr` farther than :attr:`rot_near` from the target.
        rot_near: Distance (m) within which the orientation gets the full gain :attr:`kr`.
        k_posture: Gain of the null-space pull towards :data:`REST_POSTURE`.
        free_pitch: Align only the finger axis with the target's, leaving the pitch free.
        stall_after: A phase's ``stall`` test applies once it has run more than this many steps.
    """

    damping: float = 0.05
    kp: float = 10.0
    kr: float = 8.0
    max_speed: float = 1.5
    rot_weight: float = 0.3
    rot_weight_far: float = 0.25
    rot_near: float = 0.12
    k_posture: float = 0.0
    free_pitch: bool = False
    stall_after: int = 6


@dataclass(frozen=True)
class KnobParams:
    """The knob script's tunables (:class:`KitchenScriptedExpert`'s ``knob``).

    Attributes:
        knob_preturn: Wrist turn (rad) of the open gripper's approach (:data:`KNOB_PRETURN`).
        turn_lead: How far (rad) the wrist's turn target leads the knob's angle.
        knob_joint: Make the approach a joint-space move.
        knob_front_tol, knob_onto_tol: The approach's tolerances (m) in front of and onto the knob.
        stall: The approach's stall threshold (m per step; :attr:`Phase.stall`).
    """

    knob_preturn: float = KNOB_PRETURN
    turn_lead: float = 1.2
    knob_joint: bool = True
    knob_front_tol: float = 0.035
    knob_onto_tol: float = 0.012
    stall: float = 0.004


@dataclass(frozen=True)
class DoorGraspParams:
    """The grasp-and-pull door script's tunables (:class:`KitchenScriptedExpert`'s ``door_grasp``; the
    left door's grasp script reads :attr:`door_lead` and :attr:`pull_speed`, its others are in
    :data:`LDOOR_GRASP_DEFAULTS`).

    Attributes:
        front: Pre-grasp distance (m) in front of the handle (:data:`FRONT`).
        front_tol, onto_tol: Tolerances (m) of the moves in front of and onto the handle.
        grasp_depth: How far (m) the site stops short of the handle's axis (:data:`GRASP_DEPTH`).
        close_within: Close the gripper once this near (m) on the move onto the handle; 0: never.
        close_steps: Steps of the closing phase.
        door_yaw, door_pitch: The gripper's turn (rad) about world z and tilt about the fingers' axis
            (negative: pointing down) from facing the handle.
        door_lead: How far (rad) the pull's target leads the door's angle.
        door_overshoot: How far (rad) past its goal the pull's target may go.
        turn_frac: Fraction of the pull's lead by which the gripper turns with the door.
        pull_speed: End-effector speed cap (m/s) of the pull.
        pull_joint: Make the pull a joint-space move.
    """

    front: float = FRONT
    front_tol: float = 0.04
    onto_tol: float = 0.015
    grasp_depth: float = GRASP_DEPTH
    close_within: float = 0.0
    close_steps: int = 2
    door_yaw: float = 0.0
    door_pitch: float = 0.0
    door_lead: float = -0.3
    door_overshoot: float = 0.1
    turn_frac: float = 0.0
    pull_speed: float = 1.2
    pull_joint: bool = False


MICRO_DOOR_GRASP = DoorGraspParams(door_pitch=-0.55, door_yaw=0.05, pull_speed=1.0, door_lead=-0.3, front=0.095,
                                   front_tol=0.065, onto_tol=0.027, grasp_depth=0.03)
"""``micro_open``'s grasp-script tunables (the rest: :class:`DoorGraspParams`' defaults). Found by a random
search over these values (40 reset seeds), checked on held-out seeds (README): the handle sits low (0.1 m
below the robot base), so the gripper points 0.55 rad downwards, and the joint-space moves hand over early."""

LDOOR_GRASP_DEFAULTS: dict[str, float] = dict(
    yaw=0.31, pitch=0.16, dz=-0.07, front=0.071, depth=0.025, front_tol=0.086, onto_tol=0.032, release=-0.422,
    push_yaw=0.382, push_dz=-0.07, beside_x=0.466, beside_y=0.121, in_x=0.422, in_y=0.06, deep_x=0.339,
    push_lead=-0.399, push_speed=1.964, waypoint_steps=4, waypoint_tol=0.072)
"""The parameters of the left door's grasp script (:meth:`KitchenScriptedExpert._ldoor_script`; the expert's
:attr:`ldoor` starts as a copy): grasp pose, release angle, door-frame waypoints. Values from a random search
(40 reset seeds) over the timings and waypoints, checked on 200 held-out seeds (README)."""

DOOR_PULLS = ("ldoor_open", "micro_open")
"""The tasks whose default :attr:`ControllerParams.kp` is 14 (the door pulls track their moving target
more stiffly); 10 otherwise."""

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
for the left door's grasp script, fields of the expert's :class:`ControllerParams`, :class:`KnobParams` or
:class:`DoorGraspParams` otherwise."""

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
