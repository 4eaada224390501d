"""Franka Kitchen: R3M's five single tasks rebuilt on the Gymnasium-Robotics kitchen model.

The original environments (``kitchen_<task>-v3`` from mj_envs / RoboHive v0.0.5 with R3M's
``KitchenFrankaRandomDesk`` reset, on mujoco-py) no longer install. This suite rebuilds
their semantics on the kitchen assets shipped with ``gymnasium-robotics`` and simulates
them with MuJoCo directly; Gymnasium-Robotics' own ``FrankaKitchen-v1`` (a multi-task goal
env with observation noise and a 280-step limit) is not used. Numbers are therefore
comparable across evalkit runs, not with the published mj_envs numbers; the benchmark tag
names the simulator and assets (:meth:`FrankaKitchenSuite.benchmark_tag`).

Model. ``kitchen_assets/kitchen_env_model.xml`` is loaded with MuJoCo's model editing
(``mujoco.MjSpec``) and two cameras are added to its worldbody before compiling, exactly as
the original XML defines them (RoboHive ``relay_kitchen/assets/franka_kitchen.xml``)::

    left_cap2   mode=targetbody  target body "knob 1"     pos (-1.4, -1.0, 1.8)
    right_cap2  mode=targetbody  target body "microwave"  pos ( 1.3, -0.7, 3.4)

Both models put the robot base at ``(0, 0, 1.8)`` (``euler 0 0 1.57``) and the ``desk`` body
(which holds the oven, knobs, cabinets and microwave) at ``(-0.1, 0.75, 0)``, with the
``microwave`` body at the same pose inside the desk, so the translation between the two
world frames is zero and the original positions are used unchanged. The cameras are
world-fixed and track their target body, so they follow the desk when the reset shifts it,
as in the original. The model's own cameras ``left_cap`` and ``right_cap`` are exposed too.
MuJoCo's ``Renderer`` returns rows top-down, so the old code's vertical flip (for
mujoco-py's bottom-up frames) is not needed: every camera is upright as rendered.

Control. Actions are 9-D in ``[-1, 1]``: joint velocities ``2 pi a`` rad/s (the original
config's ``vel_range`` +-4 pi / 2; clipped to ``vel_bound`` +-10 of ``franka_config.xml``),
integrated over one control step into a position target ``q + v dt`` clipped to the
config's ``pos_bound`` and sent to the model's position actuators, then ``frame_skip = 40``
physics steps of ``0.002 s``: ``dt = 0.08 s`` per step, as the original. ``q`` is the
simulator's joint position (the observation noise of FrankaKitchen-v1 is not part of this
benchmark), so the transition depends on the MuJoCo state only.

Tasks (goal joint in this model; original joint, goal; range in this model):

============ ====================== =================== ======= ==========
task         joint (qpos index)     original joint      goal    range
============ ====================== =================== ======= ==========
knob1_on     ``knob_Joint_1`` [9]   ``knob1_joint``     -1.57   [-1.57, 0]
light_on     ``light_switch`` [17]  ``lightswitch_joint`` -0.7  [-0.7, 0]
sdoor_open   ``slide_cabinet`` [19] ``slidedoor_joint`` 0.44    [0, 0.44]
ldoor_open   ``left_hinge_cabinet`` [20] ``leftdoorhinge`` -1.25 [-1.57, 0]
micro_open   ``microwave`` [22]     ``microjoint``      -1.25   [-2.094, 0]
============ ====================== =================== ======= ==========

Success (the original's ``solved``): the original goal vector covers all articulated
objects and the kettle; every joint other than the task's has its start value as goal.
A step is solved when every goal joint's error is below ``0.15 x`` that joint's range;
an episode succeeds when more than 5 of its 50 steps are solved. The goal joints here are
the 9 articulated joints (:data:`GOAL_JOINTS`, mapped by name as in the table plus
``knob_Joint_2..4`` <- ``knob2..4_joint``, ``right_hinge_cabinet`` <- ``rightdoorhinge``)
with this model's ranges, and the kettle: its original slide joints ``Tx, Ty, Tz`` (range
3.0 each) become the free joint's position, and its three hinges (range 6.28) become the
rotation angle from its start orientation (this model gives the kettle a free joint).

Reset (R3M's ``KitchenFrankaRandomDesk``): the robot starts from the original's start pose, its
keyframe 1 ("obtained from one of the RPL demonstrations", mj_envs ``relay_kitchen``: arm posture
within 0.08 rad of this model's keyframe 0, fingers open at 0.04, and that keyframe's small joint
velocities; :data:`ORIGINAL_START_QPOS`, :data:`ORIGINAL_START_QVEL`), the objects from this model's
keyframe 0 (all articulated objects at 0, as in the original's), robot joints perturbed by
``0.05 (u - 0.5) x range`` (up to +-2.5% of each joint's range), and the desk body shifted by
``U(-0.1, 0.1)`` per axis, redrawn while the start pose has more than 4 contacts (the 4 of
the kettle resting on the oven). Everything is drawn from ``np.random.default_rng(seed)``.

State. :meth:`FrankaKitchenTaskEnv.get_state` stores ``mjSTATE_INTEGRATION``; the desk
shift lives in the model (``body_pos``) and is restored by ``reset(seed)``. The kitchen envs of a
process share one ``MjModel``; each writes its own desk row back whenever its ``model`` is read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Sequence

from evalkit.envs import register_suite
from evalkit.envs.base import Expert, StepResult, Suite, TaskSpec
from evalkit.envs.franka_kitchen_env import (ACTION_SCALE, ADDED_CAMERAS, DESK_SHIFT, FRAME_SKIP, GOAL_JOINTS,
                                             KETTLE_POS_RANGE, KETTLE_ROT_RANGE, MAX_START_CONTACTS,
                                             ORIGINAL_START_QPOS, ORIGINAL_START_QVEL, ROBOT_JOINTS, ROBOT_NOISE,
                                             SOLVED_TOLERANCE, TASK_GOALS, FrankaKitchenTaskEnv, KitchenCamera,
                                             build_model, model_xml_path)
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

__all__ = ["ACTION_SCALE", "ADDED_CAMERAS", "DESK_SHIFT", "FRAME_SKIP", "GOAL_JOINTS", "HORIZON", "KETTLE_POS_RANGE",
           "KETTLE_ROT_RANGE", "MAX_START_CONTACTS", "ORIGINAL_START_QPOS", "ORIGINAL_START_QVEL", "ROBOT_JOINTS",
           "ROBOT_NOISE", "SOLVED_STEPS_TO_SUCCEED", "SOLVED_TOLERANCE", "TASK_GOALS", "FrankaKitchenSuite",
           "FrankaKitchenTaskEnv", "KitchenCamera", "build_model", "model_xml_path"]

HORIZON = 50
"""Steps per episode (the original ``max_episode_steps``)."""
SOLVED_STEPS_TO_SUCCEED = 5
"""An episode succeeds when more than this many steps are solved."""


@register_suite
class FrankaKitchenSuite(Suite):
    """R3M's five Franka Kitchen tasks on the Gymnasium-Robotics kitchen model."""

    name: ClassVar[str] = "franka_kitchen"
    tasks: ClassVar[tuple[str, ...]] = tuple(TASK_GOALS)
    cameras: ClassVar[tuple[str, ...]] = ("left_cap2", "right_cap2", "left_cap", "right_cap")
    default_camera: ClassVar[str] = "left_cap2"
    protocol_cameras: ClassVar[tuple[str, ...]] = ("left_cap2", "right_cap2")  # R3M evaluates both
    extra: ClassVar[str] = "kitchen"
    metrics: ClassVar[tuple[str, ...]] = ("success", "solved_steps")
    requires: ClassVar[tuple[str, ...]] = ("gymnasium_robotics",)
    packages: ClassVar[tuple[str, ...]] = ("gymnasium-robotics", "mujoco")
    gym_name: ClassVar[str] = "FrankaKitchen"
    policy: ClassVar[str] = "r3m"  # R3M's FCNetwork: BatchNorm1d + MLP (256, 256) tanh, last Linear x1e-2
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {  # R3M evaluation/r3meval: 20,000 steps, batch 32, Adam 1e-3, 50 rollouts per 1,000 steps
            "demos": 25,
            "seeds": [0, 1000, 2000, 3000],  # the ToBo paper's 4 seeds, spaced so that no two share an episode
            "train": {
                "unit": "step",
                "length": 20000,  # whole epochs until the step count passes 20,000 (20,007 with 25 demos)
                "batch_size": 32,
                "optimizer": "adam",
                "lr": 1.0e-3,
                "sampling": "replacement",  # BC.fit: int(N / 32) minibatches an epoch, np.random.choice(N, size=32)
                "eval_every": 1000,  # after the epoch that reaches or crosses each multiple of 1,000 steps
                "eval_offset": 0,
            },
            "eval": {
                "episodes": 50,
                "seed_mode": "epoch",  # base seed = seed + the 0-based epoch just trained; episode j: base + j
            },
        },
        "quick": {
            "demos": 5,
            "seeds": [0, 1000, 2000],
            "train": {"unit": "step", "length": 300, "batch_size": 32, "sampling": "replacement", "eval_every": 150,
                      "eval_offset": 0},
            "eval": {"episodes": 5, "seed_mode": "epoch"},
        },
    }

    def benchmark_tag(self) -> str:
        """E.g. ``kitchen-r3m5v3-gymrobotics1.4.2-assets-mujoco3.3.0``.

        Names what differs from the original (mj_envs kitchen v3 on mujoco-py): the rebuilt
        tasks (``r3m5``: R3M's five tasks, reset noise, success rule, cameras, noise-free
        proprioception, the kettle's free joint scored as the original's six joints, actions
        scaled by the original's +-2 pi rad/s, the robot starting from the original's start
        pose), their revision (``v3``; records with another revision were made by other task
        code and are never reported together with these), the Gymnasium-Robotics kitchen
        assets and their version, and the MuJoCo version. Render settings and resolution are
        named by the run's benchmark id.
        """
        v = self.versions()
        return f"kitchen-r3m5v3-gymrobotics{v['gymnasium-robotics']}-assets-mujoco{v['mujoco']}"

    def task_spec(self, task: str) -> TaskSpec:
        """50 steps, 9-D joint-velocity actions in ``[-1, 1]``, 9-D proprioception."""
        self.check_task(task)
        return TaskSpec(suite=self.name, name=task, horizon=HORIZON, action_dim=9, proprio_dim=9,
                        action_low=-1.0, action_high=1.0)

    def make_env(self, task: str, render: RenderSettings | None = None) -> FrankaKitchenTaskEnv:
        """A new env for ``task``; ``render=None`` makes one that cannot render."""
        return FrankaKitchenTaskEnv(self, task, render)

    def make_expert(self, task: str) -> Expert:
        """The scripted Jacobian controller for ``task``, its parameters planned per episode
        (:class:`~evalkit.policies.experts.franka_kitchen.KitchenPlanningExpert`)."""
        self.check_task(task)
        self.check_available()
        from evalkit.policies.experts.franka_kitchen import KitchenPlanningExpert

        return KitchenPlanningExpert(task)

    def expert_note(self, task: str) -> str | None:
        """ldoor_open keeps the benchmark's definition with the expert's measured rate (71-76%)."""
        if task == "ldoor_open":
            return ("the benchmark's task kept as defined: in about a fifth of its resets no arm configuration "
                    "reaches behind the door's handle bar (hook_reach_error), and the expert solves 89-92% of the "
                    "others; 71-76% over all resets, so its kept demos lean towards resets in reach")
        return None

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``success``: solved on more than 5 steps (the original); ``solved_steps``: how many."""
        if not steps:
            raise EvalkitError("franka_kitchen: cannot score an episode with no steps")
        n = sum(bool(s.success) for s in steps)
        return {"success": float(n > SOLVED_STEPS_TO_SUCCEED), "solved_steps": float(n)}

    def describe(self) -> dict[str, Any]:
        """Tasks, cameras, metrics and the goal-joint mapping."""
        out = super().describe()
        out["goal_joints"] = {t: {"joint": j, "goal": g, "original": o} for t, (j, g, o) in TASK_GOALS.items()}
        return out

    def load_external_demos(self, path: Path, task: str, camera: str) -> Any:
        """R3M's demo pickle ``<path>/<camera>/<task>.pickle`` (see :mod:`evalkit.external_demos`)."""
        from evalkit.external_demos import load_r3m_demos

        return load_r3m_demos(path, task, camera, proprio_dim=self.task_spec(task).proprio_dim)
