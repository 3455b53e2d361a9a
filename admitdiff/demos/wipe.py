"""Wipe demonstrator: pick the eraser (``demos.grasping``), turn the hand so the pad lines up with the X strokes,
come down on the marked area with a guarded move, rub it with F_d_z ≈ +8 N and F_d_x = the expected friction
while p_d strokes along +X, lift, come back, and stroke again a few mm aside; then let go.

Phases: reach → grasp → lift (``demos.grasping``) → approach (hand yaw ψ = −(visible pad yaw) so the pad's edges
run along X and Y; the measured in-hand offset; the pad 2.5 cm above the start of the first stroke) → contact
(descend at 1.5 cm/s until F_z > ``CONTACT_N``: this absorbs the board's hidden height error) → manipulate
(ramp F_d_z to ``wipe_force_n`` × the episode's force factor over 0.5 s, stroke +X over the marked area at
``STROKE_M_S`` with F_d_x = −``MU_EXPECTED`` F_d_z (with the force sign of ``admitdiff.keys`` the board's
friction pushes the hand back, toward −X), then lift 1.2 cm, return to the start ``STROKE_DY_M`` aside, touch
down again (guarded) and repeat, until the visible erased fraction reaches ``DONE_FRACTION`` or the strokes are
done) → release (``demos.grasping``: the eraser is left standing on the board).

Push strokes only: at hand yaw 0 a +X stroke's friction pushes the eraser into the palm, the direction the cage
holds best (3.6 N across plus 8 N up: < 1 mm creep over 2 s, tests/test_tasks_grasping.py); a −X stroke would
pull it out of the palm, where the same load moved it 9 mm.
"""

from __future__ import annotations

import numpy as np

from admitdiff import keys
from admitdiff.demos.grasping import GraspingDemonstrator
from admitdiff import geometry_np as gnp
from admitdiff.sim.tasks import tools
from admitdiff.sim.tasks.wipe import ERASED_FRACTION, ERASER_DATUM, ERASER_YAW, MARK_XY

CONTACT_N = 2.0            # N, F_z that ends a guarded descent
DESCENT_M_S = 0.015        # m/s
ABOVE_M = 0.025            # m, pad bottom above the nominal board top before the first guarded descent
MU_EXPECTED = 0.45         # the friction a teleoperator expects of felt on a whiteboard (true: hidden, 0.3-0.6)
STROKE_M_S = 0.04          # m/s, nominal stroke speed
STROKE_MARGIN_M = 0.012    # m, the pad centre overshoots the marked area's ends by this much
STROKE_DY_M = (0.0, 0.006, -0.006)   # m, Y offset of each stroke
LIFT_BETWEEN_M = 0.012     # m, lift between strokes
DONE_FRACTION = 0.99       # stop stroking once the visible erased fraction reaches this


class WipeDemonstrator(GraspingDemonstrator):
    task_name = "wipe"
    datum_slice = ERASER_DATUM

    def begin(self, obs):
        self.plan_pick(obs)
        self._approach_planned = False

    def update(self, obs):
        if self.pick_update(obs):
            return
        p = self.task.p
        F = obs[keys.WRENCH][:3]
        s = obs[keys.OBJECT_STATE]
        dt = keys.POLICY_DT
        if self.phase == "approach" and not self._approach_planned:
            self._approach_planned = True
            mark = s[MARK_XY]
            self.pad_yaw = float(s[ERASER_YAW])
            self.hand_yaw = gnp.wrap_pi(-self.pad_yaw)       # the hand's yaw that squares the pad with X/Y
            half_x = 0.5 * p["mark_size_m"][0] + STROKE_MARGIN_M - 0.5 * p["pad_size_m"][0]
            self.x_lo, self.x_hi = mark[0] - half_x, mark[0] + half_x
            self.y0 = float(mark[1])
            self.board_top = p["board_height_m"]                 # nominal: the true height is hidden
            # first rotate with the nominal in-hand offset, high above the start; then correct with the measured one
            start = np.array([self.x_lo, self.y0, self.board_top + p["pad_size_m"][2] + ABOVE_M + 0.04])
            self.move(1.6, pos=tools.grasp_ee_pos(start, self.hand_yaw) + self.offset(self.noise.pos_std_m),
                      quat=tools.grasp_quat(self.hand_yaw))
            self.hold(0.3)
            return
        if self.phase == "approach":
            off = self.tool_offset(obs)                           # measured: where the datum sits, world
            self.notes["approach_offset_m"] = off.tolist()
            start = np.array([self.x_lo, self.y0, self.board_top + p["pad_size_m"][2] + ABOVE_M])
            self.off = off
            self.move(0.9, pos=start - off + self.offset(self.noise.align_std_m))
            self.set_phase("contact")
            self._steps = 0
            return
        self._steps = getattr(self, "_steps", 0) + 1
        if self.phase == "contact":
            if F[2] > CONTACT_N or self._steps > 60:
                self.notes["contact_found"] = bool(F[2] > CONTACT_N)
                self.notes["contact_datum_z_m"] = float(s[ERASER_DATUM][2])
                self.set_phase("manipulate", pause=False)
                self.wipe_force = p["wipe_force_n"] * self.force_scale
                self.stroke = 0
                self.speed = STROKE_M_S / self.time_factor()
                self.stage = "press"
                self.ramp_left = 5
                self._steps = 0
                self.update(obs)
            else:
                self.step_to(pos=self.pos - [0.0, 0.0, DESCENT_M_S * dt])
            return
        if self.phase == "manipulate":
            self._manipulate(obs, F, s, dt)
            return
        if self.phase == "release":
            if self._released:
                self.done = True
                return
            self.release_moves(obs, self.hand_yaw)
            self._released = True

    def _manipulate(self, obs, F, s, dt) -> None:
        force = self.force.copy()
        if self.stage == "press":                                  # press first, then rub
            force[2] = min(self.wipe_force, force[2] + self.wipe_force / 5)
            self.ramp_left -= 1
            if self.ramp_left <= 0:
                self.stage = "stroke"
            self.step_to(force=force)
            return
        if self.stage == "stroke":
            pos = self.pos.copy()
            pos[0] += self.speed * dt
            target_x = self.x_hi - self.off[0]
            force[0] = -MU_EXPECTED * force[2]
            if pos[0] >= target_x:
                pos[0] = target_x
                self.stroke += 1
                self.stage = "between"
            self.step_to(pos=pos, force=force)
            return
        if self.stage == "between":
            if s[ERASED_FRACTION] >= DONE_FRACTION or self.stroke >= len(STROKE_DY_M):
                self.notes["strokes"] = int(self.stroke)
                self.notes["erased_at_release"] = float(s[ERASED_FRACTION])
                self.set_phase("release")
                self.step_to(force=np.array([0.0, 0.0, force[2]]))
                return
            up = self.pos + [0.0, 0.0, LIFT_BETWEEN_M]
            self.move(0.5, pos=up, force=np.zeros(3))
            back = up.copy()
            back[0] = self.x_lo - self.off[0]
            back[1] = self.y0 + STROKE_DY_M[self.stroke] - self.off[1]
            self.move(1.2, pos=back)
            self.stage = "descend"
            self._steps = 0
            return
        if self.stage == "descend":
            if F[2] > CONTACT_N or self._steps > 40:
                self.stage = "press"
                self.ramp_left = 5
                self._manipulate(obs, F, s, dt)
                return
            self.step_to(pos=self.pos - [0.0, 0.0, DESCENT_M_S * dt])
