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
* ``light_on``: closed gripper towards 7 cm to the right (+x) of ``light_site``; from within 3 cm
  of that point, sweep left (-x) past the switch, with a fifth of any demo noise.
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

Modules: :mod:`.params` (constants and parameter tables), :mod:`.scripts` (the phases of each
script), :mod:`.scripted` (the DLS controller), :mod:`.planner` (the suite's expert),
:mod:`.reach` (the hook's reach measure).
"""

from evalkit.policies.experts.franka_kitchen.params import (  # noqa: F401
    HOOK_DEFAULTS, HOOK_DOORS, HOOK_RANGES, HOOK_VARIANTS, N_REFINE, N_VARIANTS, SCRIPTS, TIP, VARIANT_RANGES)
from evalkit.policies.experts.franka_kitchen.planner import KitchenPlanningExpert, refine_ranges, script_variants
from evalkit.policies.experts.franka_kitchen.reach import REACH_TOLERANCE, hook_reach_error
from evalkit.policies.experts.franka_kitchen.scripted import KitchenScriptedExpert
from evalkit.policies.experts.franka_kitchen.scripts import Phase

__all__ = ["KitchenPlanningExpert", "KitchenScriptedExpert", "Phase", "REACH_TOLERANCE", "hook_reach_error",
           "refine_ranges", "script_variants", "HOOK_DEFAULTS", "HOOK_DOORS", "HOOK_RANGES", "HOOK_VARIANTS",
           "N_REFINE", "N_VARIANTS", "SCRIPTS", "TIP", "VARIANT_RANGES"]
