"""Door demonstrator: reach over the lever (hand yawed 90°, fingers along the lever), touch it with a guarded
descent, press it down with F_d_z ≈ +25 N until it unlatches, push the door open along its arc, let go.

Phases: reach → contact (guarded descent until F_z > ``CONTACT_N``) → press (lower p_d and ramp F_d_z to
``PRESS_N`` until the visible handle angle reaches the press target, between the unlatch angle and the stop)
→ manipulate (keep pressing while p_d, R_d follow the door's arc about the visible hinge line to
``PUSH_RAD``) → release (F_d → 0, lift).

Where the palm meets the lever: the palm's rear (wrist-side) edge, ``palm_lever_arm_m`` from the pivot, is the
point that presses a tilted lever, so that distance sets the force needed (task docstring). The lever runs
under the ring-finger half of the palm (``BAR_UNDER_PALM_M`` along the EE y axis), leaving ~1.5 cm between
the ring-finger side of the hand and the door face.
"""

from __future__ import annotations

import math

import numpy as np

from admitdiff import keys
from admitdiff.demos.base import Demonstrator, palm_bounds
from admitdiff.geometry_np import quat_mul, yaw_quat
from admitdiff.sim.scene import HOME_EE_QUAT
from admitdiff.sim.tasks.door import HANDLE_ANGLE, HINGE_ANGLE, HINGE_XY

# Hand orientation at the lever: home (palm down, fingers +x) yawed +90°: fingers +y, ring side +x (door),
# thumb −x (robot).
PRESS_QUAT = quat_mul(yaw_quat(math.pi / 2), HOME_EE_QUAT)
BAR_UNDER_PALM_M = 0.03     # lever axis along EE +y from ft_site: under the flat ring-finger half of the palm
FLAT_HAND = np.zeros(keys.FINGER_DIM)  # straight fingers; at zero the thumb lies beside the palm, off the lever

CONTACT_N = 4.0             # N, F_z that ends the guarded descent
DESCENT_M_S = 0.015         # m/s, guarded descent speed
PRESS_N = 25.0              # N, desired palm force on the lever (paper: 20-30 N), times the episode's factor
PRESS_M_S = 0.015           # m/s, p_d speed while pressing the lever down
PRESS_MARGIN_RAD = 0.08     # press target = unlatch angle + this (± noise), below the lever's stop
PUSH_RAD = 0.40             # door angle the push aims for (success at 0.3 rad)
PUSH_S = 2.0                # s, nominal duration of the push
LIFT_M = 0.06               # m, lift after letting go
SAFE_ABOVE_M = 0.07         # m, EE height above the touch point while the hand turns and travels


class DoorDemonstrator(Demonstrator):
    task_name = "door"
    phase_names = ("reach", "contact", "press", "manipulate", "release")
    force_phase = "manipulate"   # steady palm force on the lever while the door swings
    force_axis = 2

    def begin(self, obs):
        p = self.task.p
        hx, hy = obs[keys.OBJECT_STATE][HINGE_XY]                 # visible hinge line
        self.hinge = np.array([hx, hy])
        pivot = np.array([hx, hy, 0.0]) + self.task.handle_pivot_local()   # nominal lever pivot, world
        lo, hi = palm_bounds(self.sim)
        palm_rear, palm_depth = -lo[0], hi[2]
        self.touch = np.array([pivot[0] - BAR_UNDER_PALM_M,
                               pivot[1] + palm_rear + p["palm_lever_arm_m"],
                               pivot[2] + p["lever_radius_m"] + palm_depth])   # EE when the palm meets the lever
        n = self.noise
        self.press_target = p["unlatch_rad"] + PRESS_MARGIN_RAD + float(self.rng.uniform(-0.02, 0.02))
        self.push_rad = PUSH_RAD + float(self.rng.uniform(-0.02, 0.02))
        self.push_steps = max(5, round(PUSH_S * self.time_factor() / keys.POLICY_DT))
        self.press_force = PRESS_N * self.force_scale
        hand = self.posture(FLAT_HAND)
        # turn the hand at a safe height first (straight fingers sweep 18 cm ahead of the wrist), then come down
        above = self.touch + [0.0, 0.0, SAFE_ABOVE_M]
        turn = 0.5 * (self.pos + above)
        turn[2] = max(self.pos[2], above[2])   # turn without coming down: the fingertips pass over the door top
        self.move(0.9, pos=turn, quat=PRESS_QUAT, fingers=hand)
        self.move(0.6, pos=above + self.offset(n.pos_std_m))
        self.move(0.7, pos=self.touch + [0.0, 0.0, 0.012] + self.offset(n.align_std_m))
        self._steps_in_phase = 0
        self._released = False

    def update(self, obs):
        F = obs[keys.WRENCH][:3]
        dt = keys.POLICY_DT
        self._steps_in_phase += 1
        if self.phase == "reach":
            self._enter("contact")
        elif self.phase == "contact":
            if F[2] > CONTACT_N or self.pos[2] < self.touch[2] - 0.025 or self._steps_in_phase > 60:
                self.notes["contact_z_m"] = float(obs[keys.EE_POS][2])
                self.notes["contact_found"] = bool(F[2] > CONTACT_N)
                self._enter("press", pause=False)
                self.update(obs)
            else:
                self.step_to(pos=self.pos - [0.0, 0.0, DESCENT_M_S * dt])
        elif self.phase == "press":
            handle = obs[keys.OBJECT_STATE][HANDLE_ANGLE]
            force = self.force.copy()
            force[2] = min(self.press_force, force[2] + self.press_force / 5)   # ramp over 0.5 s
            pos = self.pos.copy()
            if handle < self.press_target and pos[2] > self.notes["contact_z_m"] - 0.035:
                pos[2] -= PRESS_M_S * dt
            elif handle >= self.press_target or self._steps_in_phase > 40:
                self.notes["press_handle_rad"] = float(handle)
                self.notes["press_force_n"] = float(F[2])
                self.p_press = self.pos.copy()
                self._phi = 0.0
                self._enter("manipulate", pause=False)
            self.step_to(pos=pos, force=force)
        elif self.phase == "manipulate":
            if self._phi >= self.push_rad:
                self.hold(0.3)
                self._enter("release")
                return
            hinge_angle = obs[keys.OBJECT_STATE][HINGE_ANGLE]
            if hinge_angle > self._phi - 0.12:     # the door follows: advance (else wait for it)
                self._phi = min(self.push_rad, self._phi + self.push_rad / self.push_steps)
            c, s = math.cos(self._phi), math.sin(self._phi)
            rel = self.p_press[:2] - self.hinge
            pos = np.array([self.hinge[0] + c * rel[0] - s * rel[1], self.hinge[1] + s * rel[0] + c * rel[1],
                            self.p_press[2]])
            self.step_to(pos=pos, quat=quat_mul(yaw_quat(self._phi), PRESS_QUAT))
        elif self.phase == "release":
            if self._released:
                self.done = True
                return
            self.move(0.5, pos=self.pos + [0.0, 0.0, 0.02], force=np.zeros(3))
            self.move(0.5, pos=self.pos + [0.0, 0.0, LIFT_M - 0.02])
            self._released = True

    def _enter(self, phase: str, pause: bool = True) -> None:
        self._steps_in_phase = 0
        self.set_phase(phase, pause=pause)
