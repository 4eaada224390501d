"""RLBench: the ToBo paper's five RLBench tasks rebuilt on MuJoCo with the Gymnasium-Robotics Franka Panda.

RLBench (``stepjam/RLBench``) runs on CoppeliaSim through PyRep; CoppeliaSim is a binary that no package
registry reachable here serves, so the original cannot be installed. This suite rebuilds the five tasks'
semantics on MuJoCo (:mod:`evalkit.envs.rlbench_scene`, :mod:`evalkit.envs.rlbench_env`), and its benchmark
tag names the rebuild, so that numbers are comparable across evalkit runs, not with RLBench's.

Tasks (variation 0) and success, as RLBench's task files register them (``rlbench/tasks/<task>.py``):

================================== ======== ============================================================
task                               paper    success (RLBench's condition -> here)
================================== ======== ============================================================
push_button                        Button   ``JointCondition(target_button_joint, 0.003)``: the plate's
                                            slide joint more than 3 mm from its start
phone_on_base                      Phone    ``DetectedCondition(phone, success)`` and ``NothingGrasped``:
                                            a phone geom overlaps the volume on the base, nothing attached
take_umbrella_out_of_umbrella_stand Umbrella ``DetectedCondition(umbrella, success, negated=True)``: no
                                            umbrella geom overlaps the stand's inner volume
stack_wine                         Wine     ``DetectedCondition(wine_bottle, success)``: a bottle geom
                                            overlaps the volume at the rack slot's floor
put_rubbish_in_bin                 Rubbish  ``DetectedCondition(rubbish, success)``: a rubbish geom
                                            overlaps the volume in the bin's lower half
================================== ======== ============================================================

A detector is a geom that collides with nothing (group 4, hidden), tested with ``mj_geomDistance``:
overlap of any part of the object, as a CoppeliaSim proximity sensor detects any part of a shape.

Reset: the task frame is drawn uniformly in the spawn area and rotated about z within the task's
``base_rotation_bounds`` (``+-pi``, ``+-pi/4`` for stack_wine), and put_rubbish_in_bin swaps the rubbish
with tomato 1 or 2 or neither (``np.random.randint(3)``), all from ``np.random.default_rng(seed)``.

Action (8-D, in ``[-1, 1]``): tool position minus ``ACTION_ORIGIN`` (3), quaternion ``(x, y, z, w)`` (4),
gripper (1; ``> 0.5`` open): RLBench's ``EndEffectorPoseViaPlanning`` + ``Discrete`` in absolute mode.
"""

from __future__ import annotations

from typing import Any, ClassVar, Sequence

from evalkit.envs import register_suite
from evalkit.envs.base import Expert, StepResult, Suite, TaskSpec
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

TASKS = ("push_button", "phone_on_base", "take_umbrella_out_of_umbrella_stand", "stack_wine", "put_rubbish_in_bin")
"""RLBench's names of the paper's Button, Phone, Umbrella, Wine and Rubbish."""
PAPER_NAMES = {"push_button": "Button", "phone_on_base": "Phone", "take_umbrella_out_of_umbrella_stand": "Umbrella",
               "stack_wine": "Wine", "put_rubbish_in_bin": "Rubbish"}
"""The paper's row names."""
HORIZON = 10
"""Pose actions per episode: evalkit's choice (RLBench sets none; RSP's is not published), twice the
longest expert's number of key poses."""
ACTION_DIM = 8
PROPRIO_DIM = 8


@register_suite
class RLBenchSuite(Suite):
    """RLBench's Button, Phone, Umbrella, Wine and Rubbish on MuJoCo."""

    name: ClassVar[str] = "rlbench"
    tasks: ClassVar[tuple[str, ...]] = TASKS
    cameras: ClassVar[tuple[str, ...]] = ("cam_front", "cam_overhead")
    default_camera: ClassVar[str] = "cam_front"
    extra: ClassVar[str] = "rlbench"
    metrics: ClassVar[tuple[str, ...]] = ("success", "invalid_actions")
    lower_is_better: ClassVar[tuple[str, ...]] = ("invalid_actions",)
    requires: ClassVar[tuple[str, ...]] = ("gymnasium_robotics",)
    packages: ClassVar[tuple[str, ...]] = ("gymnasium-robotics", "mujoco")
    gym_name: ClassVar[str] = "RLBench"
    policy: ClassVar[str] = "r3m"  # RSP's RLBench policy is not published; RSP's Kitchen agent (R3M's) is used
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {  # ToBo: 100 demos, front camera 224x224, 4 seeds, highest success; the rest is evalkit's
            "demos": 100,
            "render_size": 224,
            "crop_pct": 1.0,
            "seeds": [0, 1000, 2000, 3000],
            "train": {"unit": "step", "length": 20000, "batch_size": 32, "optimizer": "adam", "lr": 1.0e-3,
                      "sampling": "replacement", "eval_every": 1000, "eval_offset": 0},
            "eval": {"episodes": 25, "seed_mode": "same", "stop_on_done": True},
        },
        "quick": {
            "demos": 5,
            "seeds": [0, 1000, 2000],
            "train": {"unit": "step", "length": 300, "batch_size": 32, "sampling": "replacement",
                      "eval_every": 150, "eval_offset": 0},
            "eval": {"episodes": 5, "seed_mode": "same", "stop_on_done": True},
        },
    }

    def benchmark_tag(self) -> str:
        """E.g. ``rlbench5-mujoco-v1-gymrobotics1.4.2-panda-mujoco3.3.0``: the rebuild, its revision, the assets."""
        v = self.versions()
        return f"rlbench5-mujoco-v1-gymrobotics{v['gymnasium-robotics']}-panda-mujoco{v['mujoco']}"

    def task_spec(self, task: str) -> TaskSpec:
        """10 pose actions of 8 entries in ``[-1, 1]``, 8-D proprioception."""
        self.check_task(task)
        return TaskSpec(suite=self.name, name=task, horizon=HORIZON, action_dim=ACTION_DIM, proprio_dim=PROPRIO_DIM,
                        action_low=-1.0, action_high=1.0)

    def make_env(self, task: str, render: RenderSettings | None = None) -> Any:
        """A new env for ``task``; ``render=None`` makes one that cannot render."""
        from evalkit.envs.rlbench_env import RLBenchTaskEnv

        return RLBenchTaskEnv(self, task, render)

    def make_expert(self, task: str) -> Expert:
        """The key-pose expert of ``task`` (:mod:`evalkit.policies.experts.rlbench`)."""
        self.check_task(task)
        self.check_available()
        from evalkit.policies.experts.rlbench import RLBenchExpert

        return RLBenchExpert(task)

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``success``: the task succeeded on some step (RLBench ends the episode there);
        ``invalid_actions``: steps whose target had no path (0 or 1, since such a step ends the episode)."""
        if not steps:
            raise EvalkitError("rlbench: cannot score an episode with no steps")
        return {"success": float(any(s.success for s in steps)),
                "invalid_actions": float(sum(s.info.get("invalid_action", 0.0) for s in steps))}

    def describe(self) -> dict[str, Any]:
        """Tasks, cameras, metrics and the paper's names."""
        out = super().describe()
        out["paper_names"] = dict(PAPER_NAMES)
        return out
