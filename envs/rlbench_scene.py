"""The MJCF of the RLBench rebuild: a table, the Panda of Gymnasium-Robotics, the front camera and each task's objects.

RLBench's scenes are CoppeliaSim files (``rlbench/task_design.ttt`` and ``rlbench/task_ttms/<task>.ttm``),
binary models that cannot be read without CoppeliaSim, so the sizes and offsets here are evalkit's own,
chosen for the scenes the task files name (a button on a base, a phone beside its base, an umbrella in a
stand, a bottle beside a rack, rubbish and two tomatoes beside a bin), not measured from RLBench's. Everything a
task needs is data (:class:`TaskLayout`); :func:`scene_xml` writes the MJCF, :func:`build_model` compiles
it (once per task per process, copied per env, since a reset moves the static task bodies in the model).

Frames. World z is up; the table top is at :data:`TABLE_Z`; the robot base stands on the table at the
origin facing +x. Each task has a *task frame* (RLBench's task base dummy) that a reset places in the
spawn area (:data:`SPAWN_CENTRE` +- :data:`SPAWN_HALF`) rotated about z, as RLBench's
``Scene._place_task`` samples the task base in its ``SpawnBoundary``.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

TABLE_Z = 0.75
"""Height of the table top (m)."""
SPAWN_CENTRE = (0.5, 0.0)
"""Centre of the area where a reset places the task frame (world x, y)."""
SPAWN_HALF = (0.08, 0.15)
"""Half extents of that area (x, y)."""
WORKSPACE_MARGIN = 0.2
"""RLBench accepts a target within the workspace's bounding box grown by 0.2 m in x and y, and up to
1 m above it (``Scene.__init__``, ``check_target_in_workspace``)."""
WORKSPACE_LOW = np.array([SPAWN_CENTRE[0] - SPAWN_HALF[0] - 0.12 - WORKSPACE_MARGIN,
                          SPAWN_CENTRE[1] - SPAWN_HALF[1] - 0.12 - WORKSPACE_MARGIN, TABLE_Z])
"""Lower corner of the box a target position must lie in (the spawn area grown by the objects' reach, 0.12 m,
and RLBench's margin)."""
WORKSPACE_HIGH = np.array([SPAWN_CENTRE[0] + SPAWN_HALF[0] + 0.12 + WORKSPACE_MARGIN,
                           SPAWN_CENTRE[1] + SPAWN_HALF[1] + 0.12 + WORKSPACE_MARGIN, TABLE_Z + 1.0])
"""Upper corner of that box."""
ACTION_ORIGIN = np.array([SPAWN_CENTRE[0], SPAWN_CENTRE[1], TABLE_Z])
"""Action positions are world positions minus this point, so that they lie within [-1, 1]."""

FRONT_EYE = (1.45, 0.0, 1.45)
"""Where ``cam_front`` is: beyond the far edge of the table, facing the robot, as RLBench's front camera."""
FRONT_TARGET = (0.3, 0.0, 0.85)
"""The point ``cam_front`` looks at."""
FRONT_FOVY = 45.0
"""Its vertical field of view (degrees)."""

ROBOT_BODIES = tuple(f"panda0_link{i}" for i in range(8)) + ("panda0_leftfinger", "panda0_rightfinger")
"""The Panda's bodies (gravity-compensated, as a Panda's controller is)."""
ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
"""The 7 arm joints (qpos 0-6)."""
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
"""The 2 finger joints (qpos 7-8), 0 (closed) to 0.04 m (open) each."""
TCP_OFFSET = 0.235
"""The tool centre point, between the lower halves of the finger pads, on link 7's z axis (m); the
fingertips reach 0.025 m below it."""
GRASP_DETECTOR_HALF = (0.012, 0.035, 0.03)
"""Half extents of the grasp detector box at the tool centre point (tool frame: x across the finger
pads, y between the fingers, z along the approach): a graspable object overlapping it when the gripper
closes is attached to the hand, as RLBench's ``Gripper.grasp`` attaches what its proximity sensor sees."""


@dataclass(frozen=True)
class Part:
    """One MJCF primitive of a task object, in the object's frame."""

    type: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass: float = 0.0
    sensor: bool = False
    """A detector volume (RLBench's proximity sensor): collides with nothing, hidden (geom group 4)."""

    def xml(self, name: str) -> str:
        """The ``<geom>`` element."""
        size = " ".join(f"{s:g}" for s in self.size)
        pos = " ".join(f"{p:g}" for p in self.pos)
        euler = " ".join(f"{e:g}" for e in self.euler)
        rgba = " ".join(f"{c:g}" for c in self.rgba)
        mass = f' mass="{self.mass:g}"' if self.mass > 0 else ""
        if self.sensor:
            return (f'<geom name="{name}" type="{self.type}" size="{size}" pos="{pos}" euler="{euler}" '
                    f'rgba="0 1 0 0.3" contype="0" conaffinity="0" group="4" mass="0"/>')
        return (f'<geom name="{name}" type="{self.type}" size="{size}" pos="{pos}" euler="{euler}" '
                f'rgba="{rgba}"{mass} friction="1 0.05 0.001" condim="4"/>')


@dataclass(frozen=True)
class SceneObject:
    """A task object: static (moved with the task frame by the reset) or free (its own free joint).

    Attributes:
        name: Body name.
        offset: Position (x, y) of the body's origin in the task frame; z is the table top.
        parts: Its primitives.
        free: It has a free joint (it can be moved and grasped).
        yaw: Its rotation about z relative to the task frame (rad).
        children: MJCF of jointed child bodies (the button's plate on its slide joint).
    """

    name: str
    offset: tuple[float, float]
    parts: tuple[Part, ...]
    free: bool = False
    yaw: float = 0.0
    children: str = ""


@dataclass(frozen=True)
class TaskLayout:
    """What one task's scene holds and how a reset may place it.

    Attributes:
        objects: Its bodies.
        rotation: RLBench's ``base_rotation_bounds`` about z (rad): the task frame's yaw is drawn from
            ``[-rotation, rotation]``.
        graspable: The free bodies the gripper can grasp (RLBench's ``register_graspable_objects``).
        detector: The success detector: (static body, volume in its frame), RLBench's ``success``
            proximity sensor; ``None`` for the button (a joint condition).
        detected: The body the detector must (or, for the umbrella, must not) detect.
        success: How the task succeeds: ``joint`` (the button joint past its threshold), ``detected``,
            ``not_detected`` or ``detected_released`` (detected and nothing grasped).
        swap: ``(object, partner_0, partner_2)``: a reset draws ``integers(3)`` and swaps the object's
            place with ``partner_0`` on 0, with ``partner_2`` on 2 (``PutRubbishInBin.init_episode``).
    """

    objects: tuple[SceneObject, ...]
    rotation: float = math.pi
    graspable: tuple[str, ...] = field(default_factory=tuple)
    detector: tuple[str, Part] | None = None
    detected: str = ""
    success: str = "detected"
    swap: tuple[str, ...] = ()


def _ring(radius: float, height: float, thickness: float, n: int, rgba: tuple, z0: float = 0.0) -> tuple[Part, ...]:
    """An open cylinder approximated by ``n`` boxes standing on a disc (a stand, a slot)."""
    width = 2 * radius * math.tan(math.pi / n) + thickness
    parts = [Part("cylinder", (radius + thickness, 0.004), (0.0, 0.0, z0 + 0.004), rgba)]
    for i in range(n):
        a = 2 * math.pi * i / n
        parts.append(Part("box", (thickness / 2, width / 2, height / 2),
                          (radius * math.cos(a) + thickness / 2 * math.cos(a),
                           radius * math.sin(a) + thickness / 2 * math.sin(a), z0 + height / 2), rgba, (0, 0, a)))
    return tuple(parts)


BUTTON_TRAVEL = 0.012
"""How far the button's plate can be pushed down (m)."""
BUTTON_PRESSED = 0.003
"""RLBench's ``JointCondition(target_button_joint, 0.003)``: pressed when moved more than 3 mm."""
BUTTON_TOP = 0.05
"""Height of the button plate's top above the table, unpressed (m)."""
STAND_RADIUS, STAND_HEIGHT = 0.05, 0.15
"""The umbrella stand's inner radius and wall height (m)."""
SLOT_RADIUS, SLOT_HEIGHT, SLOT_FLOOR = 0.042, 0.05, 0.03
"""The wine rack slot's inner radius, wall height and floor height above the table (m)."""
BIN_HALF, BIN_HEIGHT, BIN_WALL = (0.075, 0.075), 0.1, 0.006
"""The bin's inner half extents (x, y), wall height and wall thickness (m)."""

_BUTTON_PLATE = """
<body name="target_button_topPlate" pos="0 0 0">
  <joint name="target_button_joint" type="slide" axis="0 0 1" range="-{travel} 0" limited="true"
         stiffness="200" springref="0" damping="2"/>
  <geom name="target_button_topPlate_geom" type="cylinder" size="0.02 0.006" pos="0 0 {z}" rgba="1 0 0 1"
        mass="0.02" friction="1 0.05 0.001"/>
</body>"""
"""The button plate: a child body on a sprung slide joint (RLBench's ``target_button_joint``)."""

_MAROON = (0.5, 0.0, 0.0, 1.0)
_RED = (1.0, 0.0, 0.0, 1.0)

LAYOUTS: dict[str, TaskLayout] = {
    "push_button": TaskLayout(
        objects=(SceneObject("push_button_target", (0.0, 0.0), (
            Part("box", (0.045, 0.045, 0.01), (0, 0, 0.01), _MAROON),
            Part("cylinder", (0.028, 0.002), (0, 0, 0.022), _RED)),  # the wrap, red in variation 0
            children=_BUTTON_PLATE.format(travel=BUTTON_TRAVEL, z=BUTTON_TOP - 0.006)),), success="joint"),
    "phone_on_base": TaskLayout(
        objects=(SceneObject("phone_base", (0.0, 0.08), (
                     Part("box", (0.085, 0.045, 0.01), (0, 0, 0.01), (0.15, 0.15, 0.18, 1)),
                     Part("box", (0.085, 0.004, 0.006), (0, 0.049, 0.016), (0.15, 0.15, 0.18, 1)))),
                 SceneObject("phone", (0.0, -0.08), (
                     Part("box", (0.07, 0.03, 0.006), (0, 0, 0.006), (0.05, 0.05, 0.05, 1), mass=0.15),
                     Part("box", (0.062, 0.026, 0.0005), (0, 0, 0.0121), (0.1, 0.2, 0.35, 1))), free=True)),
        graspable=("phone",), detected="phone", success="detected_released",
        detector=("phone_base", Part("box", (0.06, 0.03, 0.004), (0, 0, 0.024), sensor=True))),
    "take_umbrella_out_of_umbrella_stand": TaskLayout(
        objects=(SceneObject("umbrella_stand", (0.0, 0.0),
                             _ring(STAND_RADIUS, STAND_HEIGHT, 0.006, 10, (0.3, 0.3, 0.35, 1))),
                 SceneObject("umbrella", (0.0, 0.0), (
                     Part("capsule", (0.008, 0.15), (0, 0, 0.17), (0.2, 0.2, 0.2, 1), mass=0.05),
                     Part("cylinder", (0.03, 0.1), (0, 0, 0.19), (0.1, 0.2, 0.6, 1), mass=0.15),
                     Part("cylinder", (0.013, 0.04), (0, 0, 0.345), (0.35, 0.2, 0.1, 1), mass=0.05)), free=True)),
        graspable=("umbrella",), detected="umbrella", success="not_detected",
        detector=("umbrella_stand", Part("cylinder", (STAND_RADIUS, STAND_HEIGHT / 2), (0, 0, STAND_HEIGHT / 2),
                                         sensor=True))),
    "stack_wine": TaskLayout(
        objects=(SceneObject("wine_rack", (0.0, 0.09), (
                     Part("box", (0.07, 0.07, SLOT_FLOOR / 2), (0, 0, SLOT_FLOOR / 2), (0.45, 0.3, 0.15, 1)),)
                  + _ring(SLOT_RADIUS, SLOT_HEIGHT, 0.008, 10, (0.45, 0.3, 0.15, 1), z0=SLOT_FLOOR)),
                 SceneObject("wine_bottle", (0.0, -0.09), (
                     Part("cylinder", (0.032, 0.09), (0, 0, 0.09), (0.1, 0.35, 0.1, 1), mass=0.4),
                     Part("cylinder", (0.012, 0.05), (0, 0, 0.23), (0.1, 0.35, 0.1, 1), mass=0.05)), free=True)),
        rotation=math.pi / 4, graspable=("wine_bottle",), detected="wine_bottle",
        detector=("wine_rack", Part("cylinder", (SLOT_RADIUS - 0.01, 0.005), (0, 0, SLOT_FLOOR + 0.008 + 0.005),
                                    sensor=True))),  # StackWine.base_rotation_bounds: +-pi/4 about z
    "put_rubbish_in_bin": TaskLayout(
        objects=(SceneObject("bin", (0.0, 0.1), (
                     Part("box", (BIN_HALF[0] + BIN_WALL, BIN_HALF[1] + BIN_WALL, 0.004), (0, 0, 0.004),
                          (0.3, 0.3, 0.3, 1)),
                     Part("box", (BIN_WALL / 2, BIN_HALF[1] + BIN_WALL, BIN_HEIGHT / 2),
                          (BIN_HALF[0] + BIN_WALL / 2, 0, BIN_HEIGHT / 2), (0.3, 0.3, 0.3, 1)),
                     Part("box", (BIN_WALL / 2, BIN_HALF[1] + BIN_WALL, BIN_HEIGHT / 2),
                          (-BIN_HALF[0] - BIN_WALL / 2, 0, BIN_HEIGHT / 2), (0.3, 0.3, 0.3, 1)),
                     Part("box", (BIN_HALF[0], BIN_WALL / 2, BIN_HEIGHT / 2),
                          (0, BIN_HALF[1] + BIN_WALL / 2, BIN_HEIGHT / 2), (0.3, 0.3, 0.3, 1)),
                     Part("box", (BIN_HALF[0], BIN_WALL / 2, BIN_HEIGHT / 2),
                          (0, -BIN_HALF[1] - BIN_WALL / 2, BIN_HEIGHT / 2), (0.3, 0.3, 0.3, 1)))),
                 SceneObject("rubbish", (0.0, -0.08), (
                     Part("box", (0.018, 0.018, 0.016), (0, 0, 0.016), (0.85, 0.85, 0.8, 1), mass=0.02),), free=True),
                 SceneObject("tomato1", (0.085, -0.08), (
                     Part("sphere", (0.024,), (0, 0, 0.024), (0.85, 0.1, 0.05, 1), mass=0.08),), free=True),
                 SceneObject("tomato2", (-0.085, -0.08), (
                     Part("sphere", (0.024,), (0, 0, 0.024), (0.85, 0.1, 0.05, 1), mass=0.08),), free=True)),
        graspable=("rubbish",), detected="rubbish", swap=("rubbish", "tomato2", "tomato1"),
        detector=("bin", Part("box", (BIN_HALF[0], BIN_HALF[1], 0.025), (0, 0, 0.008 + 0.025), sensor=True))),
}
"""Each task's scene (the RLBench task names)."""

def _assets_root() -> Path:
    import gymnasium_robotics

    return Path(gymnasium_robotics.__file__).parent / "envs" / "assets" / "kitchen_franka" / "franka_assets"


def _include_body(path: Path) -> str:
    """The contents of a ``<mujocoinclude>`` file, without the wrapper."""
    text = path.read_text()
    start = text.index("<mujocoinclude>") + len("<mujocoinclude>")
    return text[start:text.rindex("</mujocoinclude>")]


def _look_at_xyaxes(eye: tuple, target: tuple) -> str:
    """MJCF ``xyaxes`` of a camera at ``eye`` looking at ``target`` with world z up in the image."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    x = np.cross(forward, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, forward)
    return " ".join(f"{v:.6f}" for v in np.concatenate([x, y]))


def _object_xml(obj: SceneObject, layout: TaskLayout) -> str:
    parts = "\n".join(p.xml(f"{obj.name}_geom{i}") for i, p in enumerate(obj.parts))
    if layout.detector is not None and layout.detector[0] == obj.name:
        parts += "\n" + layout.detector[1].xml("success")
    joint = f'<freejoint name="{obj.name}_free"/>' if obj.free else ""
    return (f'<body name="{obj.name}" pos="{obj.offset[0]:g} {obj.offset[1]:g} {TABLE_Z:g}">{joint}\n'
            f'{parts}\n{obj.children}</body>')


def scene_xml(task: str) -> str:
    """The whole MJCF of ``task`` (meshes from Gymnasium-Robotics' Franka assets)."""
    root = _assets_root()
    layout = LAYOUTS[task]
    assets = _include_body(root / "assets.xml").replace('meshdir="franka_assets/meshes"',
                                                       f'meshdir="{root / "meshes"}"')
    objects = "\n".join(_object_xml(o, layout) for o in layout.objects)
    welds = "\n".join(f'<weld name="grasp_{g}" body1="panda0_link7" body2="{g}" active="false" '
                      f'solref="0.01 1"/>' for g in layout.graspable)
    return f"""<mujoco model="rlbench_{task}">
{assets}
<option timestep="0.002" integrator="implicitfast"/>
<size nuserdata="7"/>
<visual><global offwidth="640" offheight="640"/></visual>
<worldbody>
  <light pos="0.5 0 2.5" dir="0 0 -1" diffuse="0.8 0.8 0.8" directional="true"/>
  <light pos="1.5 0.5 2" dir="-1 -0.3 -1" diffuse="0.4 0.4 0.4"/>
  <geom name="floor" type="plane" size="3 3 0.1" rgba="0.35 0.3 0.28 1"/>
  <geom name="table" type="box" size="0.55 0.75 {TABLE_Z / 2:g}" pos="0.45 0 {TABLE_Z / 2:g}" rgba="0.72 0.6 0.45 1"
        friction="1 0.05 0.001"/>
  <camera name="cam_front" pos="{' '.join(map(str, FRONT_EYE))}" xyaxes="{_look_at_xyaxes(FRONT_EYE, FRONT_TARGET)}"
          fovy="{FRONT_FOVY:g}"/>
  <camera name="cam_overhead" pos="0.5 0 2.2" xyaxes="0 -1 0 1 0 0" fovy="45"/>
  <body name="robot_base" pos="0 0 {TABLE_Z:g}">
{_include_body(root / "chain.xml")}
  </body>
{objects}
</worldbody>
{_include_body(root / "actuator.xml")}
<equality>
{welds}
</equality>
</mujoco>"""


@functools.lru_cache(maxsize=8)
def _compiled(task: str) -> Any:
    import mujoco

    spec = mujoco.MjSpec.from_string(scene_xml(task))
    for name in ROBOT_BODIES:
        spec.body(name).gravcomp = 1.0
    link7 = spec.body("panda0_link7")
    link7.add_site(name="tcp", pos=[0.0, 0.0, TCP_OFFSET], quat=[0.92388, 0.0, 0.0, -0.382683], size=[0.005] * 3,
                   group=5)
    # The gripper's grasp detector (RLBench's attach proximity sensor between the fingers).
    link7.add_geom(name="grasp_detector", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(GRASP_DETECTOR_HALF),
                   pos=[0.0, 0.0, TCP_OFFSET], quat=[0.92388, 0.0, 0.0, -0.382683], contype=0, conaffinity=0,
                   group=4, mass=0.0, rgba=[0, 1, 0, 0.3])
    return spec.compile()


def build_model(task: str) -> Any:
    """A fresh ``MjModel`` of ``task`` (each env owns one: the reset moves the static task bodies)."""
    return copy.deepcopy(_compiled(task))
