"""Draw demonstrator: pick the marker out of its holder (``demos.grasping``), put the felt tip over the path's first
key point, touch down with a guarded move, trace the polyline through the visible key points with a steady
F_d_z, then lift the tip off the board.

Phases: reach → grasp → lift (``demos.grasping``) → approach (the measured tip 2 cm above the nominal board top
at the first key point) → contact (descend at 1 cm/s until F_z > ``CONTACT_N``: absorbs the hidden board height
error) → manipulate (ramp F_d_z to ``draw_force_n`` × the episode's force factor over 0.5 s, lower p_d until
F_z reaches 80 % of it (the marker first slides up the few mm of play in the cage), then move a target
point along the polyline at ``DRAW_M_S``; each step p_d's xy goes where the measured tip offset puts the tip on
the target (corrections of at most ``TIP_STEP_M``: the marker tilts a little in the cage as the tip drags), with
F_d_xy = −``MU_EXPECTED`` F_d_z along the motion: the board's friction pushes the hand back; p_d's z creeps by
up to ``PRESS_CREEP_M`` per step toward where F_z = F_d_z, as a teleoperator presses on when the force fades)
→ release (F_d → 0,
lift the tip 3 cm; the marker stays in the hand: dropping it on its felt tip could break it).
"""

from __future__ import annotations

import numpy as np

from admitdiff import keys
from admitdiff.demos.grasping import GraspingDemonstrator
from admitdiff.sim.tasks.draw import INKED_FRACTION, KEY_POINTS, MARKER_DATUM, PATH_KEY_XY, TIP_POS

CONTACT_N = 1.0            # N, F_z that ends the guarded descent (inside the ink band)
DESCENT_M_S = 0.006        # m/s (the marker slides a few mm in the cage before its collar meets the ring finger)
ABOVE_M = 0.02             # m, tip above the nominal board top before the descent
DRAW_M_S = 0.02            # m/s along the path (nominal; scaled by the episode's time factor)
TIP_STEP_M = 0.005         # m, largest tip correction of p_d per step (the path advances 2 mm per step)
MU_EXPECTED = 0.3          # the friction a teleoperator expects of felt on a whiteboard (true: hidden)
END_DWELL_S = 0.3          # s, hold at the last point before lifting
SEEK_FRACTION = 0.8        # after touching, lower p_d until F_z reaches this fraction of F_d_z ...
SEEK_M_S = 0.005           # ... at this speed ...
SEEK_MAX_M = 0.012         # ... by at most this much (the collar's play is ~8 mm)
PRESS_CREEP_M = 0.0005     # m per step of p_d z at a 100 % force error while drawing


class DrawDemonstrator(GraspingDemonstrator):
    task_name = "draw"
    datum_slice = MARKER_DATUM

    def begin(self, obs):
        self.plan_pick(obs)
        self._planned = False

    def update(self, obs):
        if self.pick_update(obs):
            return
        s = obs[keys.OBJECT_STATE]
        if self.phase == "approach":
            self._approach(obs, s)
            return
        self._steps += 1
        if self.phase == "contact":
            self._contact(obs, s)
        elif self.phase == "manipulate":
            self._manipulate(obs, s)
        elif self.phase == "release":
            if self._released:
                self.done = True
                return
            self.move(0.4, force=np.zeros(3), noisy_time=False)
            self.move(0.6, pos=self.pos + [0.0, 0.0, 0.03])
            self._released = True

    def _approach(self, obs, s) -> None:
        """Carry the marker high over the path's first key point, then lower it there with the measured tip offset."""
        p, tip = self.task.p, s[TIP_POS]
        key = s[PATH_KEY_XY].reshape(KEY_POINTS, 2)
        if not self._planned:                       # carry high, then correct with the measured tip offset
            self._planned = True
            self.key = key.copy()
            off = tip - obs[keys.EE_POS]
            tgt = np.array([key[0, 0], key[0, 1], p["board_height_m"] + ABOVE_M + 0.03])
            self.move(1.5, pos=tgt - off + self.offset(self.noise.pos_std_m))
            self.hold(0.3)
            return
        off = tip - obs[keys.EE_POS]
        tgt = np.array([key[0, 0], key[0, 1], p["board_height_m"] + ABOVE_M])
        self.move(0.8, pos=tgt - off + self.offset(self.noise.align_std_m))
        self.set_phase("contact")
        self._steps = 0

    def _contact(self, obs, s) -> None:
        """Descend until the wrist feels the board, then plan the drawing along the key points."""
        p, F, tip, dt = self.task.p, obs[keys.WRENCH][:3], s[TIP_POS], keys.POLICY_DT
        if F[2] > CONTACT_N or self._steps > 100:
            self.notes["contact_found"] = bool(F[2] > CONTACT_N)
            self.notes["contact_tip_z_m"] = float(tip[2])
            self.set_phase("manipulate", pause=False)
            self.draw_force = p["draw_force_n"] * self.force_scale
            self.speed = DRAW_M_S / self.time_factor()
            seg = np.linalg.norm(np.diff(self.key, axis=0), axis=1)
            self.s_knots = np.concatenate([[0.0], np.cumsum(seg)])
            self.s_along = 0.0
            self.ramp_left = 5
            self.seek, self.sought = True, 0.0
            self.dwell = round(END_DWELL_S / dt)
            self.update(obs)
        else:
            self.step_to(pos=self.pos - [0.0, 0.0, DESCENT_M_S * dt])

    def _manipulate(self, obs, s) -> None:
        """Ramp the press up, seek the force, follow the path under it, dwell at the end and release."""
        F, tip, dt = obs[keys.WRENCH][:3], s[TIP_POS], keys.POLICY_DT
        force = self.force.copy()
        if self.ramp_left > 0:
            self.ramp_left -= 1
            force[2] = min(self.draw_force, force[2] + self.draw_force / 5)
            self.step_to(force=force)
            return
        if self.seek and F[2] < SEEK_FRACTION * self.draw_force and self.sought < SEEK_MAX_M:
            # the marker slides up a few mm in the cage before its lower collar carries the force: come down
            # until the force is felt (a teleoperator presses until it is)
            self.sought += SEEK_M_S * dt
            self.step_to(pos=self.pos - [0.0, 0.0, SEEK_M_S * dt])
            return
        if self.seek:
            self.seek = False
            self.z_seated = float(self.pos[2])
            self.notes["sought_m"] = float(self.sought)
        total = self.s_knots[-1]
        if self.s_along >= total:
            if self.dwell > 0:
                self.dwell -= 1
                force[:2] = 0.0
                self.step_to(force=force)
                return
            self.notes["inked_at_release"] = float(s[INKED_FRACTION])
            self.set_phase("release")
            self.update(obs)
            return
        self.s_along = min(total, self.s_along + self.speed * dt)
        want = np.array([np.interp(self.s_along, self.s_knots, self.key[:, 0]),
                         np.interp(self.s_along, self.s_knots, self.key[:, 1])])
        i = min(int(np.searchsorted(self.s_knots, self.s_along, side="right")) - 1, KEY_POINTS - 2)
        direction = self.key[i + 1] - self.key[i]
        n = np.linalg.norm(direction)
        direction = direction / n if n > 1e-9 else np.zeros(2)
        pos = self.pos.copy()
        pos[:2] = obs[keys.EE_POS][:2] + np.clip(want - tip[:2], -TIP_STEP_M, TIP_STEP_M)
        # keep feeling the force: where F_z falls short of F_d_z (the marker tilts in the cage as it drags and
        # its collar lifts off the ring finger) p_d creeps down, where it exceeds it p_d creeps up
        err = float(np.clip((self.draw_force - F[2]) / self.draw_force, -1.0, 1.0))
        pos[2] = float(np.clip(pos[2] - PRESS_CREEP_M * err, self.z_seated - SEEK_MAX_M, self.z_seated + 0.003))
        force[:2] = -MU_EXPECTED * force[2] * direction
        self.step_to(pos=pos, force=force)

