"""Insertion (paper Sec. V-A, "Insertion (grasping and twisting)"): grasp a charger-like plug standing in a dock
placed at random, bring it over a hole marked with a 2 cm ring of blue tape on a socket board, and insert it.
The hole's true position is off the marked one by a hidden error of a few mm, and its square opening must be
matched by turning the plug's square prong.

Scene (primitives, world frame, the table top at z = 0)::

    plug_dock (static): block with a generous square hole; the plug stands in it, its lower collar on the rim
    plug (free body; tool frame of ``tools``: origin at the grip datum = top of the lower collar, z up)
      spool grip (shaft, two collars) + a square prong (box) below the lower collar
    socket (static, moved at reset): a board (four wall boxes around a square hole + a floor), frame at the
      hole's top centre, yawed; its height carries a hidden error
      └─ socket_tape (static): visual ring of blue tape, 2 cm across, at the NOMINAL hole position (the hole is
         ``hole_offset`` away from it: hidden)

Seated (``success``): the prong is in the hole and inserted to within ``seat_tolerance_m`` of its full length
(the lower collar then rests on the board). Jam (``failure``): the plug presses on the socket with more than
``jam_force_n`` for ``jam_time_s`` while its insertion depth gains less than 0.5 mm: judged at 20 Hz in
``physics_hook`` over a sliding window of ``jam_time_s``, jammed when at least ``JAM_FRACTION`` of the window's
samples are above the force (so one chattering sample of a rim contact does not reset it) and the depth rose
by less than 0.5 mm across it. A wedged or misaligned plug pushed hard, which a real socket or plug would not
survive.

Visible state (``object_state``, 11): plug grip datum x, y, z (m), plug yaw (rad), prong tip centre x, y, z (m;
the plug tilts a little in the cage, so the tip is not straight below the datum), marked hole centre x, y (m),
board yaw (rad), insertion depth (m, prong tip below the board's top face; 0 when outside the hole). Hidden:
the hole's offset from the tape, the board's height error, the prong-socket friction.
"""

from __future__ import annotations

import math
from collections import deque

import mujoco
import numpy as np
from numba import carray, cfunc, njit

from admitdiff import geometry_np as gnp
from admitdiff.sim import kernels
from admitdiff.sim.tasks import tools
from admitdiff.sim.tasks.base import Task, TaskConfig, register

_REQUIRED = {
    "prong_half_m": "half width of the square prong, m",
    "prong_length_m": "prong length below the lower collar, m",
    "hole_clearance_m": "hole half width minus prong half width, m",
    "socket_half_m": "half size of the square socket board, m",
    "socket_height_m": "nominal height of the socket board's top face above the table, m",
    "socket_floor_m": "floor thickness under the hole (hole depth = height - floor), m",
    "tape_diameter_m": "diameter of the blue tape ring marking the hole, m",
    "dock_half_m": "half size of the dock block, m",
    "dock_hole_half_m": "half width of the dock's hole, m",
    "dock_height_m": "dock height, m",
    "plug_mass_kg": "plug mass, kg",
    "seat_tolerance_m": "success: inserted to within this of the prong length, m",
    "jam_force_n": "failure: plug-socket normal force above this ...",
    "jam_time_s": "... for JAM_FRACTION of a window this long without progress, s",
}
_RANDOMIZED = ("plug_x_m", "plug_y_m", "plug_yaw_rad", "hole_x_m", "hole_y_m", "board_yaw_rad",
               "hole_offset_x_m", "hole_offset_y_m", "socket_height_error_m", "plug_friction")
_JAM_EVERY = 25            # physics steps between jam checks (20 Hz)
_JAM_PROGRESS_M = 0.0005   # depth gain that counts as progress
JAM_FRACTION = 0.8         # of the jam window's samples above jam_force_n

# ---- object_state layout (OBJECT_STATE_DIM,): what a camera sees (indices into it) ---------------------------
PLUG_DATUM = slice(0, 3)   # m, world: the plug's grip datum (its body origin)
PLUG_YAW = 3               # rad, about world z: heading of the plug body's x axis
PRONG_TIP = slice(4, 7)    # m, world: the prong tip's centre (the plug tilts in the cage: not below the datum)
MARK_XY = slice(7, 9)      # m, world: the MARKED hole centre x, y (the true hole is off it by a hidden offset)
BOARD_YAW = 9              # rad, about world z: the socket board's heading
INSERTION_DEPTH = 10       # m, prong tip below the board's top face; 0 when outside the hole
OBJECT_STATE_DIM = 11


@register
class InsertionTask(Task):
    """Insert the plug's prong into the (mis-marked) hole to full depth without jamming it."""

    name = "insertion"
    object_state_dim = OBJECT_STATE_DIM   # layout: PLUG_DATUM, PLUG_YAW, PRONG_TIP, MARK_XY, BOARD_YAW, INSERTION_DEPTH
    progress_index = INSERTION_DEPTH
    failure_outcome = "jam"

    def __init__(self, cfg: TaskConfig):
        super().__init__(cfg)
        self.p = tools.check_task_params(cfg, _REQUIRED, _RANDOMIZED)
        p = self.p
        if p["dock_hole_half_m"] <= math.sqrt(2) * p["prong_half_m"]:
            raise ValueError("insertion params: dock_hole_half_m must exceed the prong's half diagonal "
                             f"({math.sqrt(2) * p['prong_half_m']:.4f} m) so the plug can stand in the dock at any yaw")
        depth = p["socket_height_m"] - p["socket_floor_m"]
        if depth <= p["prong_length_m"]:
            raise ValueError(f"insertion params: hole depth ({depth:.4f} m) must exceed prong_length_m "
                             f"({p['prong_length_m']}) so the collar, not the prong tip, seats")
        if p["seat_tolerance_m"] >= p["prong_length_m"]:
            raise ValueError("insertion params: seat_tolerance_m must be below prong_length_m")
        self.hole_half = p["prong_half_m"] + p["hole_clearance_m"]

    # ------------------------------------------------------------------ scene
    def build(self, spec: mujoco.MjSpec) -> None:
        p = self.p
        G = tools.G
        # dock: the plug stands in it, its lower collar resting on the rim
        dock = spec.worldbody.add_body(name="plug_dock", pos=[0.44, 0.2, p["dock_height_m"]])
        tools.add_square_hole(dock, "plug_dock", p["dock_half_m"], p["dock_hole_half_m"], p["dock_height_m"], 0.004,
                              rgba=[0.45, 0.45, 0.5, 1.0], low_sides_m=0.001)
        # socket board, frame at the hole's top centre
        sock = spec.worldbody.add_body(name="socket", pos=[0.55, -0.04, p["socket_height_m"]])
        tools.add_square_hole(sock, "socket", p["socket_half_m"], self.hole_half, p["socket_height_m"],
                              p["socket_floor_m"], rgba=[0.85, 0.85, 0.8, 1.0], friction=(0.3, 0.005, 0.0001),
                              solref=[0.004, 1.0])
        tape = sock.add_body(name="socket_tape", pos=[0, 0, 0])
        r_t = 0.5 * p["tape_diameter_m"]
        for i in range(8):                      # an octagonal ring of tape, 3 mm wide
            a = i * math.pi / 4
            tape.add_geom(name=f"socket_tape_{i}", type=G.mjGEOM_BOX, size=[0.0015, r_t * math.tan(math.pi / 8), 0.0004],
                          pos=[r_t * math.cos(a), r_t * math.sin(a), 0.0005], quat=list(gnp.yaw_quat(a)),
                          rgba=[0.15, 0.35, 0.95, 1.0], **tools.VISUAL)
        # the plug
        plug = spec.worldbody.add_body(name="plug", pos=[0.44, 0.2, p["dock_height_m"] + 2 * tools.COLLAR_HALF])
        plug.add_freejoint(name="plug_free")
        m = p["plug_mass_kg"]
        tools.add_spool(plug, "plug", 0.8 * m, rgba=[0.15, 0.15, 0.18, 1.0])
        h, L = p["prong_half_m"], p["prong_length_m"]
        plug.add_geom(name="plug_prong", type=G.mjGEOM_BOX, size=[h, h, 0.5 * L],
                      pos=[0, 0, -2 * tools.COLLAR_HALF - 0.5 * L], mass=0.2 * m, rgba=[0.8, 0.7, 0.3, 1.0],
                      friction=[0.6, 0.005, 0.0001], condim=tools.TOOL_CONDIM, solref=list(tools.HARD_END_SOLREF),
                      priority=1)

    def bind(self, sim) -> None:
        m = sim.model
        self.plug_body = tools.body_id(m, "plug")
        self.dock_body = tools.body_id(m, "plug_dock")
        self.socket_body = tools.body_id(m, "socket")
        self.tape_body = tools.body_id(m, "socket_tape")
        self.prong_geom = tools.geom_id(m, "plug_prong")
        self.socket_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == self.socket_body and m.geom_contype[g]}
        self._prong_tip = 2 * tools.COLLAR_HALF + self.p["prong_length_m"]    # datum to prong tip, m
        self._jam_steps = max(1, round(self.p["jam_time_s"] / (_JAM_EVERY * m.opt.timestep)))
        self._reset_jam()

    def _reset_jam(self) -> None:
        self._tick = np.array([0.0, _JAM_EVERY])   # [physics steps so far, steps between checks]: _jam_tick
        self._window: deque[tuple[bool, float]] = deque(maxlen=self._jam_steps)   # (above the force?, depth m)
        self.jammed = False
        self.max_contact_force = 0.0

    # ------------------------------------------------------------------ episode
    def reset(self, sim, rng: np.random.Generator) -> dict[str, float]:
        m, d = sim.model, sim.data
        p = self.p
        params = self.cfg.sample(rng)
        m.body_pos[self.dock_body] = [params["plug_x_m"], params["plug_y_m"], p["dock_height_m"]]
        yaw_b = params["board_yaw_rad"]
        Rb = gnp.rot_z(yaw_b)
        off = np.array([params["hole_offset_x_m"], params["hole_offset_y_m"], 0.0])   # hidden, world
        hole = np.array([params["hole_x_m"], params["hole_y_m"], 0.0]) + off
        hole[2] = p["socket_height_m"] + params["socket_height_error_m"]                # hidden
        m.body_pos[self.socket_body] = hole
        m.body_quat[self.socket_body] = gnp.yaw_quat(yaw_b)
        m.body_pos[self.tape_body] = Rb.T @ (-off)             # the tape marks the nominal position
        m.geom_friction[self.prong_geom, 0] = params["plug_friction"]                  # hidden
        tools.set_free_pose(m, d, self.plug_body,
                            [params["plug_x_m"], params["plug_y_m"], p["dock_height_m"] + 2 * tools.COLLAR_HALF],
                            gnp.yaw_quat(params["plug_yaw_rad"]))
        self._reset_jam()
        mujoco.mj_forward(m, d)
        sim.robot.reset()
        return params

    def physics_hook(self, sim) -> None:
        if _jam_tick(self._tick):
            self.physics_event(sim)

    def physics_gate(self, sim):
        """The step count is compiled (:func:`_jam_tick`); the jam check runs in Python every _JAM_EVERY steps."""
        return _JAM_GATE, self._tick

    def physics_event(self, sim) -> None:
        f = tools.contact_force_between(sim.model, sim.data, self.plug_body, self.socket_geoms)
        self.max_contact_force = max(self.max_contact_force, f)
        seated = self.success(sim)                                   # pressing a seated plug is not a jam
        self._window.append((f > self.p["jam_force_n"] and not seated, self.insertion_depth(sim)))
        if len(self._window) < self._jam_steps:
            return
        over = sum(o for o, _ in self._window)
        depths = [dep for _, dep in self._window]
        progress = max(depths) - depths[0]                           # still going in: not a jam
        if over >= JAM_FRACTION * self._jam_steps and progress <= _JAM_PROGRESS_M:
            self.jammed = True

    # ------------------------------------------------------------------ state
    def hole_frame(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """True hole top centre (3,) and board rotation (3, 3), world (hidden position: for predicates/tests)."""
        m = sim.model
        q = m.body_quat[self.socket_body]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q)
        return m.body_pos[self.socket_body].copy(), R.reshape(3, 3)

    def prong_tip(self, sim) -> np.ndarray:
        d = sim.data
        return d.xpos[self.plug_body] - d.xmat[self.plug_body].reshape(3, 3)[:, 2] * self._prong_tip

    def insertion_depth(self, sim) -> float:
        """m: how far the prong tip is below the board's top face, if the tip is inside the hole's opening."""
        hole, R = self.hole_frame(sim)
        tip = self.prong_tip(sim)
        local = R.T @ (tip - hole)
        if max(abs(local[0]), abs(local[1])) > self.hole_half + 0.001:
            return 0.0
        return float(max(0.0, -local[2]))

    def object_state(self, sim) -> np.ndarray:
        d, m = sim.data, sim.model
        hole, R = self.hole_frame(sim)
        s = np.empty(OBJECT_STATE_DIM)
        s[PLUG_DATUM] = d.xpos[self.plug_body]
        s[PLUG_YAW] = gnp.yaw_of(d.xmat[self.plug_body].reshape(3, 3))
        s[PRONG_TIP] = self.prong_tip(sim)
        s[MARK_XY] = (hole + R @ m.body_pos[self.tape_body])[:2]
        s[BOARD_YAW] = gnp.yaw_of(R)
        s[INSERTION_DEPTH] = self.insertion_depth(sim)
        return s

    def success(self, sim) -> bool:
        return self.insertion_depth(sim) >= self.p["prong_length_m"] - self.p["seat_tolerance_m"]

    def failure(self, sim) -> str | None:
        if self.jammed:
            return (f"jam: the plug pressed on the socket with > {self.p['jam_force_n']:.0f} N for "
                    f"{self.p['jam_time_s']:.1f} s without going in")
        return None


@njit(cache=True)
def _jam_tick(st):
    """Count one physics step in ``st[0]``; 1 on every ``st[1]``-th (the jam check's 20 Hz)."""
    st[0] += 1.0
    return 1 if st[0] % st[1] == 0.0 else 0


@cfunc(kernels.GATE_SIG, cache=True)
def _jam_tick_c(st, n_st, qpos, nq, sensordata, nsensor, eq_active, neq, xpos, xmat, nbody):
    return _jam_tick(carray(st, n_st))


_JAM_GATE = kernels.gate_function(_jam_tick_c)
