"""Wiping (paper Sec. V-A, "Wiping (rubbing)"): grasp an eraser placed at random, move to the marked area of a
whiteboard and rub it clean, pressing along Z while moving along X.

Scene (primitives, world frame, the table top at z = 0)::

    wipe_board (static; moved at reset): whiteboard box, top at ``board_height_m`` + the hidden height error
      └─ wipe_marks (static; moved at reset): a grid of visual-only ink cells lying on the board's top face
    eraser (free body; tool frame of ``tools``: origin at the grip datum, z up)
      felt pad box below the datum (it is the lower collar of the spool grip) + the spool shaft and upper collar
      4 box sites on the pad's bottom face, one per quadrant, each with a MuJoCo ``touch`` sensor

Erasing (``physics_hook``, every 500 Hz step): a quadrant whose touch sensor reads, low-passed at 20 Hz, at least ``erase_force_n``/4
(the pad pressing with ``erase_force_n`` when flat) erases the ink cells under that quadrant's footprint on the
board. A light touch, or a tilted pad that presses only on one edge, erases only where it presses. The cells
are visual geoms: an erased cell turns transparent, so the cameras see the board get clean.

Hand: the side grasp of ``tools`` (palm normal along +x at hand yaw 0, fingers along −y, the eraser standing in
front of the palm). Pressing the pad onto the board pushes the pad's top face up against the ring finger: the
pressing force is carried by the fingers' servos, not by friction. A stroke toward +X (the palm normal at hand
yaw 0) puts the friction across the shaft and into the palm, the direction the cage holds best
(``docs/tasks.md``).

Visible state (``object_state``, 9): eraser grip datum x, y, z (m), eraser yaw (rad), board centre x, y (m),
marked-area centre x, y (m), erased fraction. Hidden: the board's height error, the pad-board friction and
contact stiffness (``geom_solref`` time constant of the pad, which has contact priority).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import carray, cfunc, njit

from admitdiff import geometry_np as gnp
from admitdiff.sim import kernels
from admitdiff.sim.tasks import tools
from admitdiff.sim.tasks.base import Task, TaskConfig, register

_REQUIRED = {
    "board_size_m": "whiteboard size [x, y], m",
    "board_thickness_m": "whiteboard thickness, m",
    "board_height_m": "nominal whiteboard top height above the table, m",
    "mark_size_m": "marked area [x, y], m",
    "mark_cell_m": "ink cell pitch, m (cells are centred in the marked area)",
    "pad_size_m": "felt pad size [x, y, z], m",
    "eraser_mass_kg": "eraser mass (pad + grip), kg",
    "erase_force_n": "pad normal force that erases (a quadrant erases at a quarter of it), N",
    "erased_fraction": "success: this fraction of the ink cells erased",
    "wipe_force_n": "nominal pressing force of the demonstrator, N",
}
_RANDOMIZED = ("eraser_x_m", "eraser_y_m", "eraser_yaw_rad", "board_x_m", "board_y_m", "mark_dx_m", "mark_dy_m",
               "board_height_error_m", "board_friction", "board_timeconst_s")
_INK = (0.1, 0.15, 0.55, 1.0)   # blue marker ink
ERASE_FILTER_HZ = 20.0          # Hz, low-pass on each quadrant's force before the erase test (the F/T sensor's)
_BOARD_BITS = dict(contype=1, conaffinity=1)

# ---- object_state layout (OBJECT_STATE_DIM,): what a camera sees (indices into it) ---------------------------
ERASER_DATUM = slice(0, 3)   # m, world: the eraser's grip datum (its body origin)
ERASER_YAW = 3               # rad, about world z: heading of the eraser body's x axis
BOARD_XY = slice(4, 6)       # m, world: the whiteboard's centre x, y
MARK_XY = slice(6, 8)        # m, world: the marked (inked) area's centre x, y
ERASED_FRACTION = 8          # in [0, 1]: the share of the marked area's ink cells erased so far
OBJECT_STATE_DIM = 9


@register
class WipeTask(Task):
    """Erase >= 90 % of the ink cells of the marked area with the eraser, pressing at least ``erase_force_n``."""

    name = "wipe"
    object_state_dim = OBJECT_STATE_DIM   # layout: ERASER_DATUM, ERASER_YAW, BOARD_XY, MARK_XY, ERASED_FRACTION
    progress_index = ERASED_FRACTION
    progress_is_share = True

    def __init__(self, cfg: TaskConfig):
        super().__init__(cfg)
        self.p = tools.check_task_params(cfg, _REQUIRED, _RANDOMIZED)
        p = self.p
        if not 0 < p["erased_fraction"] <= 1:
            raise ValueError(f"wipe params.erased_fraction must be in (0, 1], got {p['erased_fraction']}")
        for k, n in (("board_size_m", 2), ("mark_size_m", 2), ("pad_size_m", 3)):
            if len(p[k]) != n:
                raise ValueError(f"wipe params.{k} must have {n} values, got {p[k]}")
        lo, _ = cfg.randomization["board_timeconst_s"]
        if lo < 0.004:
            raise ValueError(f"wipe randomization.board_timeconst_s must be >= 0.004 s (2 physics steps), got {lo}")
        # ink cells: a grid centred in the marked area, in the marks body frame
        mx, my = p["mark_size_m"]
        c = p["mark_cell_m"]
        nx, ny = max(1, int(round(mx / c))), max(1, int(round(my / c)))
        xs = (np.arange(nx) - 0.5 * (nx - 1)) * c
        ys = (np.arange(ny) - 0.5 * (ny - 1)) * c
        self.cells_local = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)   # (N, 2) m
        self.n_cells = len(self.cells_local)

    # ------------------------------------------------------------------ scene
    def build(self, spec: mujoco.MjSpec) -> None:
        p = self.p
        bx, by = p["board_size_m"]
        t = p["board_thickness_m"]
        board = spec.worldbody.add_body(name="wipe_board", pos=[0.55, -0.07, p["board_height_m"]])
        # board frame: origin at the top face centre
        board.add_geom(name="wipe_board_top", type=tools.G.mjGEOM_BOX, size=[0.5 * bx, 0.5 * by, 0.5 * t],
                       pos=[0, 0, -0.5 * t], rgba=[0.95, 0.95, 0.93, 1.0], friction=[0.1, 0.005, 0.0001],
                       solref=[0.006, 1.0], **_BOARD_BITS)
        marks = board.add_body(name="wipe_marks", pos=[0, 0, 0])
        self.cell_names = tools.add_marks(marks, "wipe_ink", self.cells_local, 0.45 * p["mark_cell_m"], 0.0005, _INK)
        # the eraser
        e = spec.worldbody.add_body(name="eraser", pos=[0.44, 0.2, p["pad_size_m"][2]])
        e.add_freejoint(name="eraser_free")
        px, py, pz = (0.5 * v for v in p["pad_size_m"])
        m = p["eraser_mass_kg"]
        e.add_geom(name="eraser_pad", type=tools.G.mjGEOM_BOX, size=[px, py, pz], pos=[0, 0, -pz], mass=0.6 * m,
                   rgba=[0.25, 0.25, 0.3, 1.0], friction=[0.45, 0.005, 0.0001], condim=tools.TOOL_CONDIM,
                   solref=list(tools.FELT_SOLREF), priority=1)
        tools.add_spool(e, "eraser", 0.4 * m, lower_collar=False)
        for i, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
            e.add_site(name=f"eraser_q{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5 * px + 0.001, 0.5 * py + 0.001, 0.004],
                       pos=[sx * 0.5 * px, sy * 0.5 * py, -2 * pz], group=4)
            spec.add_sensor(name=f"eraser_touch{i}", type=mujoco.mjtSensor.mjSENS_TOUCH,
                            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"eraser_q{i}")
        self._quadrant_signs = np.array([(1, 1), (-1, 1), (-1, -1), (1, -1)], float)

    def bind(self, sim) -> None:
        m = sim.model
        self.board_body = tools.body_id(m, "wipe_board")
        self.marks_body = tools.body_id(m, "wipe_marks")
        self.eraser_body = tools.body_id(m, "eraser")
        self.board_geom = tools.geom_id(m, "wipe_board_top")
        self.pad_geom = tools.geom_id(m, "eraser_pad")
        self.cell_geoms = np.array([tools.geom_id(m, n) for n in self.cell_names])
        self.touch_adr = np.array([tools.sensor_adr(m, f"eraser_touch{i}") for i in range(4)])
        if not np.array_equal(self.touch_adr, self.touch_adr[0] + np.arange(4)):
            raise RuntimeError("wipe: the four touch sensors must be contiguous in sensordata")
        self._t0 = int(self.touch_adr[0])
        self._ink_rgba = np.array(_INK)
        self._thr = 0.25 * self.p["erase_force_n"]
        self._alpha = gnp.lowpass_alpha(ERASE_FILTER_HZ, m.opt.timestep)
        # the gate's state (_erase_filter): [touch adr, alpha, threshold N, the 4 quadrants' low-passed force N]
        self._gate_st = np.zeros(3 + 4)
        self._gate_st[:3] = self._t0, self._alpha, self._thr
        self.quadrant_force_filtered = self._gate_st[3:]      # N, low-passed touch reading per pad quadrant
        self._half = 0.5 * np.array(self.p["pad_size_m"][:2])
        self.erased = np.zeros(self.n_cells, bool)
        self.cells_world = np.zeros((self.n_cells, 2))

    # ------------------------------------------------------------------ episode
    def reset(self, sim, rng: np.random.Generator) -> dict[str, float]:
        m, d = sim.model, sim.data
        p = self.p
        params = self.cfg.sample(rng)
        bz = p["board_height_m"] + params["board_height_error_m"]          # hidden
        m.body_pos[self.board_body] = [params["board_x_m"], params["board_y_m"], bz]
        m.body_pos[self.marks_body] = [params["mark_dx_m"], params["mark_dy_m"], 0.0]
        m.geom_friction[self.pad_geom, 0] = params["board_friction"]       # hidden (the pad's priority: its values rule)
        m.geom_solref[self.pad_geom, 0] = params["board_timeconst_s"]      # hidden: pad-board contact stiffness
        self.erased[:] = False
        self.quadrant_force_filtered[:] = 0.0
        m.geom_rgba[self.cell_geoms] = self._ink_rgba
        self.cells_world = self.cells_local + [params["board_x_m"] + params["mark_dx_m"],
                                               params["board_y_m"] + params["mark_dy_m"]]
        yaw = params["eraser_yaw_rad"]
        tools.set_free_pose(m, d, self.eraser_body, [params["eraser_x_m"], params["eraser_y_m"], p["pad_size_m"][2]],
                            gnp.yaw_quat(yaw))
        mujoco.mj_forward(m, d)
        sim.robot.reset()
        return params

    def physics_hook(self, sim) -> None:
        if _erase_filter(sim.data.sensordata, self._gate_st):
            self.physics_event(sim)

    def physics_gate(self, sim):
        """The quadrant filter is compiled (:func:`_erase_filter`); erasing runs in Python while pressed."""
        return _ERASE_GATE, self._gate_st

    def physics_event(self, sim) -> None:
        self._erase(sim, self.quadrant_force_filtered >= self._thr)

    def _erase(self, sim, pressed: np.ndarray) -> None:
        d = sim.data
        R = d.xmat[self.eraser_body].reshape(3, 3)
        c = d.xpos[self.eraser_body]
        rel = self.cells_world - c[:2]                  # (N, 2)
        lx = rel @ R[:2, 0]                             # pad-frame coordinates (the pad is upright when pressed)
        ly = rel @ R[:2, 1]
        inside = (np.abs(lx) <= self._half[0]) & (np.abs(ly) <= self._half[1])
        if not inside.any():
            return
        q = np.where(lx >= 0, np.where(ly >= 0, 0, 3), np.where(ly >= 0, 1, 2))   # quadrant per cell
        new = inside & pressed[q] & ~self.erased
        if new.any():
            self.erased |= new
            sim.model.geom_rgba[self.cell_geoms[new], 3] = 0.0

    def object_state(self, sim) -> np.ndarray:
        d, m = sim.data, sim.model
        b = m.body_pos[self.board_body]
        s = np.empty(OBJECT_STATE_DIM)
        s[ERASER_DATUM] = d.xpos[self.eraser_body]
        s[ERASER_YAW] = gnp.yaw_of(d.xmat[self.eraser_body].reshape(3, 3))
        s[BOARD_XY] = b[:2]
        s[MARK_XY] = b[:2] + m.body_pos[self.marks_body][:2]
        s[ERASED_FRACTION] = self.erased_fraction()
        return s

    # ------------------------------------------------------------------ predicates
    def erased_fraction(self) -> float:
        return float(self.erased.mean())

    def pad_force(self, sim) -> np.ndarray:
        """(4,) N, the quadrants' normal forces (touch sensors)."""
        return sim.data.sensordata[self._t0:self._t0 + 4].copy()

    def success(self, sim) -> bool:
        return self.erased_fraction() >= self.p["erased_fraction"]


@njit(cache=True)
def _erase_filter(sensordata, st):
    """One physics step of the quadrant filter (``st`` of ``Wipe.bind``); 1 when a quadrant presses hard enough
    to erase. Judged on the quadrant forces low-passed at ERASE_FILTER_HZ (the F/T sensor's 20 Hz), not on the
    raw 500 Hz touch readings: a rattling pad's contact impulses neither erase nor stop erasing on their own."""
    t0 = int(st[0])
    f_max, fq_max = -np.inf, -np.inf
    for i in range(4):
        f_max = max(f_max, sensordata[t0 + i])
        fq_max = max(fq_max, st[3 + i])
    if f_max <= 0.0 and fq_max < 1e-3:          # no contact and nothing left to decay: most steps
        return 0
    fq_max = -np.inf
    for i in range(4):
        st[3 + i] += st[1] * (sensordata[t0 + i] - st[3 + i])
        fq_max = max(fq_max, st[3 + i])
    return 0 if fq_max < st[2] else 1


@cfunc(kernels.GATE_SIG, cache=True)
def _erase_filter_c(st, n_st, qpos, nq, sensordata, nsensor, eq_active, neq, xpos, xmat, nbody):
    return _erase_filter(carray(sensordata, nsensor), carray(st, n_st))


_ERASE_GATE = kernels.gate_function(_erase_filter_c)
