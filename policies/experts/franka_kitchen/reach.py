"""The reach measure of the hooked doors: how close the fingertips can get behind the handle's bar."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from evalkit.policies.experts.franka_kitchen.params import HOOK_DEFAULTS, HOOK_DOORS, TIP

if TYPE_CHECKING:
    from evalkit.envs.base import TaskEnv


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
