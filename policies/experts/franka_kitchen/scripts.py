"""Each kitchen task's script: a list of :class:`Phase` es, each a target pose of the end effector
read off the current state (so the desk shift is followed) and a gripper command."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from evalkit.policies.experts.franka_kitchen.params import (
    CLOSE, FORWARD, HOOK_DOORS, KNOB_DEPTH, OPEN, PULL_DEPTH, TIP, DoorGraspParams, KnobParams)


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
        noise: Fraction of the demos' execution noise (``protocol.demo_noise``) that the actions
            of this phase get (the expert's :attr:`noise_scale`): below 1 for a contact move that
            the full noise spoils; it does nothing without demo noise.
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
    noise: float = 1.0


class KitchenScripts:
    """The phases of each task's scripts, built from the tunables of the expert that inherits this
    (:class:`~evalkit.policies.experts.franka_kitchen.scripted.KitchenScriptedExpert`: its :attr:`knob`,
    :attr:`door_grasp`, :attr:`hook` and :attr:`ldoor`)."""

    task: str
    knob: KnobParams
    door_grasp: DoorGraspParams
    hook: dict[str, Any]
    ldoor: dict[str, Any]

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
        pre = _rot_y(self.knob.knob_preturn) @ FORWARD
        front = lambda env: (self._site(env, site) + [0.0, -KNOB_DEPTH - 0.04, 0.0], pre)
        onto = lambda env: (self._site(env, site) + [0.0, -KNOB_DEPTH, 0.0], pre)

        def turn(env: Any) -> tuple[np.ndarray, np.ndarray]:
            angle = -self._qpos(env, "knob_Joint_1")  # the knob turns about -y; the wrist about +y
            return (self._site(env, site) + [0.0, -KNOB_DEPTH, 0.0],
                    _rot_y(min(angle + self.knob.turn_lead, 1.9)) @ FORWARD)

        k = self.knob
        return [Phase(front, OPEN, 25, k.knob_front_tol, latch=True, joint=k.knob_joint, stall=k.stall),
                Phase(onto, OPEN, 4, k.knob_onto_tol),
                Phase(turn, CLOSE, 50)]

    def _light_script(self) -> list[Phase]:
        # The sweep starts 3 cm before the corner (v6; 1 cm before) and gets a fifth of the demo
        # noise: the closed fingertips lie parallel to the lever, so a hand 1-2 cm off its axis
        # slides over or under it, and policies cloned from noisy demos rode over it (README).
        site = "light_site"
        right = lambda env: (self._site(env, site) + [0.07, -0.01, 0.0], FORWARD)
        push = lambda env: (self._site(env, site) + [-0.10, -0.01, 0.0], FORWARD)
        return [Phase(right, CLOSE, 30, 0.03), Phase(push, CLOSE, 50, latch=True, noise=0.2)]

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
            want = max(angle + self.door_grasp.door_lead, p["release"] - 0.15)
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
                Phase(pull, CLOSE, 16, speed=self.door_grasp.pull_speed, until=released),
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
            rot = _rot_z(yaw(env) + self.door_grasp.door_yaw) @ _rot_x(self.door_grasp.door_pitch) @ FORWARD
            return self._site(env, site) - depth * rot[:, 2], rot

        front = lambda env: facing(env, self.door_grasp.front)
        onto = lambda env: facing(env, self.door_grasp.grasp_depth)

        def pull(env: Any) -> tuple[np.ndarray, np.ndarray]:
            m, d = env.model, env.data
            jid = m.joint(joint).id
            anchor = np.array(d.xanchor[jid])
            angle = self._qpos(env, joint)
            want = max(angle + self.door_grasp.door_lead, goal - self.door_grasp.door_overshoot)
            # The grasp point on the door (mid-pad on the handle), not the gripper: the target
            # stays tied to the door and cannot run away from it.
            grip = facing(env, PULL_DEPTH)[0]
            offset = grip - anchor
            offset[2] = 0.0
            pos = anchor + _rot_z(want - angle) @ offset
            pos[2] = grip[2]
            return pos, _rot_z(self.door_grasp.turn_frac * (want - angle)) @ facing(env, PULL_DEPTH)[1]

        g = self.door_grasp
        return [Phase(front, OPEN, 25, g.front_tol, latch=True, joint=True),
                Phase(onto, OPEN, 10, g.onto_tol, joint=True, close_within=g.close_within),
                Phase(onto, CLOSE, g.close_steps, joint=True),
                Phase(pull, CLOSE, 50, joint=g.pull_joint, speed=g.pull_speed)]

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
