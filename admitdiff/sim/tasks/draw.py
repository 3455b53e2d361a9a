"""Drawing (paper Sec. V-A, "Drawing (scratching)"): grasp a marker held in a fixture and trace a target path on a
whiteboard while keeping a steady force along Z.

Scene (primitives, world frame, the table top at z = 0)::

    marker_holder (static): block with a square hole; the marker stands in it tip down, its lower collar on the rim
    marker (free body; tool frame of ``tools``: origin at the grip datum, z up): spool grip + a felt tip (capsule)
      below the lower collar; a sphere site on the tip's end carries a MuJoCo ``touch`` sensor
    draw_board (static; moved at reset): whiteboard, top at ``board_height_m`` + the hidden height error
      └─ draw_path (static; moved and turned at reset): ``path_points`` visual dots along the target path

Target path: one of the shapes ``line``, ``arc``, ``V``, ``L``, ``Z`` (drawn at random), of random size, heading
and place on the board. Every shape is the polyline through ``KEY_POINTS`` key points (an arc's key points lie on
the arc: 6 chords of at most 30°, < 1 mm from the circle at these sizes); the key points are visible
(``object_state``) and the dots are spread evenly along that polyline.

Ink (``physics_hook``, every 500 Hz step): while the tip's normal force (touch sensor, low-passed at 20 Hz) is
inside [``ink_force_min_n``, ``ink_force_max_n``], the dots within ``ink_radius_m`` of the tip (in the board plane, tip
within 2 mm of the board's surface) are inked; an inked dot turns dark. Above ``break_force_n`` (low-passed at 5 Hz) the felt tip
breaks: ``failure`` reports it and the episode is over. Success: at least ``inked_fraction`` of the dots inked.

Visible state (``object_state``, 21): marker grip datum x, y, z (m), tip end x, y, z (m), the path's 7 key points
(x, y) in order (m, world), inked fraction. Hidden: the board's height error and the tip-board friction.
"""

from __future__ import annotations

import math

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
    "tip_radius_m": "felt tip radius, m",
    "tip_length_m": "felt tip length below the lower collar (capsule, caps included), m",
    "holder_half_m": "half size of the marker holder block, m",
    "holder_hole_half_m": "half width of the holder's hole, m",
    "holder_height_m": "holder height, m",
    "marker_mass_kg": "marker mass, kg",
    "path_points": "number of ink dots along the path",
    "ink_radius_m": "a dot is inked when the tip passes within this distance, m",
    "ink_force_min_n": "ink flows at tip forces from ...",
    "ink_force_max_n": "... up to this, N",
    "break_force_n": "failure: the felt tip breaks above this force, N",
    "inked_fraction": "success: this fraction of the dots inked",
    "draw_force_n": "nominal tip force of the demonstrator, N",
}
_RANDOMIZED = ("marker_x_m", "marker_y_m", "board_x_m", "board_y_m", "path_dx_m", "path_dy_m", "path_yaw_rad",
               "path_size_m", "path_shape", "board_height_error_m", "board_friction")
SHAPES = ("line", "arc", "V", "L", "Z")
KEY_POINTS = 7
BREAK_FILTER_HZ = 5.0                  # Hz, low-pass on the tip force before the break test (a sustained force)
INK_FILTER_HZ = 20.0                   # Hz, low-pass on the tip force before the ink band test
# ---- object_state layout (OBJECT_STATE_DIM,): what a camera sees (indices into it) ---------------------------
MARKER_DATUM = slice(0, 3)                    # m, world: the marker's grip datum (its body origin)
TIP_POS = slice(3, 6)                         # m, world: the felt tip's end (see DrawTask.tip_position)
PATH_KEY_XY = slice(6, 6 + 2 * KEY_POINTS)    # m, world: the path's KEY_POINTS key points, (x, y) pairs in order
INKED_FRACTION = 6 + 2 * KEY_POINTS           # in [0, 1]: the share of the path's dots inked so far
OBJECT_STATE_DIM = INKED_FRACTION + 1
_DOT_RGBA = (0.55, 0.65, 0.92, 1.0)    # target dots, light blue (5 mm wide: a line even at 96 px)
_INK_RGBA = (0.05, 0.1, 0.45, 1.0)     # inked


def shape_key_points(shape: str, size: float) -> np.ndarray:
    """(KEY_POINTS, 2) m: the shape's polyline in its own frame (centred, unit heading), ``size`` across."""
    h = 0.5 * size
    if shape == "line":
        pts = [(-h, 0.0), (h, 0.0)]
    elif shape == "arc":                       # 150° of a circle of radius h, its chord centred on the origin
        a = np.linspace(-np.deg2rad(75), np.deg2rad(75), KEY_POINTS)
        return np.stack([h * np.sin(a), h * (np.cos(a) - np.cos(a[0])) - 0.5 * h * (1 - np.cos(a[0]))], -1)
    elif shape == "V":
        pts = [(-h, h), (0.0, -h), (h, h)]
    elif shape == "L":
        pts = [(-h, h), (-h, -h), (h, -h)]
    elif shape == "Z":
        pts = [(-h, h), (h, h), (-h, -h), (h, -h)]
    else:
        raise ValueError(f"unknown path shape {shape!r}; choices are {list(SHAPES)}")
    pts = np.asarray(pts, float)
    # pad to KEY_POINTS by splitting the longest segments (keeps every corner a key point)
    while len(pts) < KEY_POINTS:
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        i = int(np.argmax(seg))
        pts = np.insert(pts, i + 1, 0.5 * (pts[i] + pts[i + 1]), axis=0)
    return pts


def resample_polyline(pts: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) points evenly spaced by arc length along the polyline ``pts`` (K, 2), ends included."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], -1)


@register
class DrawTask(Task):
    """Trace the target path with the marker: >= 80 % of the dots inked, the tip never pressed past its break force."""

    name = "draw"
    object_state_dim = OBJECT_STATE_DIM   # layout: MARKER_DATUM, TIP_POS, PATH_KEY_XY, INKED_FRACTION
    progress_index = INKED_FRACTION
    progress_is_share = True
    failure_outcome = "broken tip"

    def __init__(self, cfg: TaskConfig):
        super().__init__(cfg)
        self.p = tools.check_task_params(cfg, _REQUIRED, _RANDOMIZED)
        p = self.p
        if not p["ink_force_min_n"] < p["ink_force_max_n"] < p["break_force_n"]:
            raise ValueError("draw params: need ink_force_min_n < ink_force_max_n < break_force_n, got "
                             f"{p['ink_force_min_n']}, {p['ink_force_max_n']}, {p['break_force_n']}")
        if not p["ink_force_min_n"] < p["draw_force_n"] < p["ink_force_max_n"]:
            raise ValueError("draw params: draw_force_n must lie inside the ink band")
        if not 0 < p["inked_fraction"] <= 1:
            raise ValueError(f"draw params.inked_fraction must be in (0, 1], got {p['inked_fraction']}")
        if p["holder_hole_half_m"] <= p["tip_radius_m"]:
            raise ValueError("draw params: holder_hole_half_m must exceed tip_radius_m")
        lo, hi = cfg.randomization["path_shape"]
        if not (0 <= lo and hi <= len(SHAPES)):
            raise ValueError(f"draw randomization.path_shape indexes {list(SHAPES)}: must lie in [0, {len(SHAPES)}], "
                             f"got [{lo}, {hi}]")
        self.n_dots = int(p["path_points"])
        if self.n_dots < 2:
            raise ValueError(f"draw params.path_points must be >= 2, got {p['path_points']}")
        self.tip_end = 2 * tools.COLLAR_HALF + p["tip_length_m"]      # datum to the tip's end, m

    # ------------------------------------------------------------------ scene
    def build(self, spec: mujoco.MjSpec) -> None:
        p = self.p
        G = tools.G
        holder = spec.worldbody.add_body(name="marker_holder", pos=[0.44, 0.2, p["holder_height_m"]])
        tools.add_square_hole(holder, "marker_holder", p["holder_half_m"], p["holder_hole_half_m"],
                              p["holder_height_m"], 0.004, rgba=[0.45, 0.45, 0.5, 1.0], low_sides_m=0.001)
        bx, by = p["board_size_m"]
        t = p["board_thickness_m"]
        board = spec.worldbody.add_body(name="draw_board", pos=[0.55, -0.08, p["board_height_m"]])
        board.add_geom(name="draw_board_top", type=G.mjGEOM_BOX, size=[0.5 * bx, 0.5 * by, 0.5 * t],
                       pos=[0, 0, -0.5 * t], rgba=[0.95, 0.95, 0.93, 1.0], friction=[0.1, 0.005, 0.0001],
                       solref=[0.005, 1.0])
        path = board.add_body(name="draw_path", pos=[0, 0, 0])
        self.dot_names = tools.add_marks(path, "draw_dot", np.zeros((self.n_dots, 2)), 0.0025, 0.0005, _DOT_RGBA)
        marker = spec.worldbody.add_body(name="marker", pos=[0.44, 0.2, p["holder_height_m"] + 2 * tools.COLLAR_HALF])
        marker.add_freejoint(name="marker_free")
        m = p["marker_mass_kg"]
        tools.add_spool(marker, "marker", 0.85 * m, rgba=[0.92, 0.92, 0.95, 1.0], collar_rgba=[0.1, 0.15, 0.6, 1.0])
        r, L = p["tip_radius_m"], p["tip_length_m"]
        marker.add_geom(name="marker_tip", type=G.mjGEOM_CAPSULE, size=[r, 0.5 * L - r, 0],
                        pos=[0, 0, -2 * tools.COLLAR_HALF - 0.5 * L], mass=0.15 * m, rgba=list(_INK_RGBA),
                        friction=[0.3, 0.005, 0.0001], condim=tools.TOOL_CONDIM, solref=list(tools.FELT_SOLREF),
                        priority=1)
        marker.add_site(name="marker_tip_site", type=G.mjGEOM_SPHERE, size=[r + 0.0015, 0, 0],
                        pos=[0, 0, -self.tip_end + r], group=4)
        spec.add_sensor(name="marker_touch", type=mujoco.mjtSensor.mjSENS_TOUCH, objtype=mujoco.mjtObj.mjOBJ_SITE,
                        objname="marker_tip_site")

    def bind(self, sim) -> None:
        m = sim.model
        self.holder_body = tools.body_id(m, "marker_holder")
        self.board_body = tools.body_id(m, "draw_board")
        self.path_body = tools.body_id(m, "draw_path")
        self.marker_body = tools.body_id(m, "marker")
        self.board_geom = tools.geom_id(m, "draw_board_top")
        self.tip_geom = tools.geom_id(m, "marker_tip")
        self.dot_geoms = np.array([tools.geom_id(m, n) for n in self.dot_names])
        self.touch = tools.sensor_adr(m, "marker_touch")
        self.inked = np.zeros(self.n_dots, bool)
        self.dots_world = np.zeros((self.n_dots, 2))
        self.key_world = np.zeros((KEY_POINTS, 2))
        self.broken = False
        self.max_tip_force = 0.0
        self.tip_force_filtered = 0.0
        self.tip_force_ink = 0.0
        dt = m.opt.timestep
        self._alpha = gnp.lowpass_alpha(BREAK_FILTER_HZ, dt)
        self._alpha_ink = gnp.lowpass_alpha(INK_FILTER_HZ, dt)
        self.shape = SHAPES[0]
        self._band = (self.p["ink_force_min_n"], self.p["ink_force_max_n"])
        self._r2 = self.p["ink_radius_m"] ** 2
        self._tip_st()[:_FILT] = (self.touch, self._alpha, self._alpha_ink, *self._band, self.p["break_force_n"])

    # ------------------------------------------------------------------ episode
    def reset(self, sim, rng: np.random.Generator) -> dict[str, float]:
        m, d = sim.model, sim.data
        p = self.p
        params = self.cfg.sample(rng)
        bz = p["board_height_m"] + params["board_height_error_m"]            # hidden
        self.board_top = bz
        m.body_pos[self.board_body] = [params["board_x_m"], params["board_y_m"], bz]
        m.geom_friction[self.tip_geom, 0] = params["board_friction"]          # hidden (the tip's priority: it rules)
        m.body_pos[self.holder_body] = [params["marker_x_m"], params["marker_y_m"], p["holder_height_m"]]
        self.shape = SHAPES[min(int(math.floor(params["path_shape"])), len(SHAPES) - 1)]
        key = shape_key_points(self.shape, params["path_size_m"])
        yaw = params["path_yaw_rad"]
        R2 = gnp.rot_z(yaw)[:2, :2]
        key_local = key @ R2.T                                                   # in the path body frame
        dots_local = resample_polyline(key_local, self.n_dots)
        off = np.array([params["path_dx_m"], params["path_dy_m"]])
        m.body_pos[self.path_body] = [off[0], off[1], 0.0]
        m.geom_pos[self.dot_geoms, 0] = dots_local[:, 0]
        m.geom_pos[self.dot_geoms, 1] = dots_local[:, 1]
        m.geom_rgba[self.dot_geoms] = _DOT_RGBA
        centre = np.array([params["board_x_m"], params["board_y_m"]]) + off
        self.key_world = key_local + centre
        self.dots_world = dots_local + centre
        self.inked[:] = False
        self.broken = False
        self.max_tip_force = 0.0
        self.tip_force_filtered = 0.0
        self.tip_force_ink = 0.0
        tools.set_free_pose(m, d, self.marker_body,
                            [params["marker_x_m"], params["marker_y_m"], p["holder_height_m"] + 2 * tools.COLLAR_HALF],
                            [1.0, 0.0, 0.0, 0.0])
        mujoco.mj_forward(m, d)
        sim.robot.reset()
        return params

    def physics_hook(self, sim) -> None:
        if _tip_filters(sim.data.sensordata, self._tip_st()):
            self.physics_event(sim)

    def physics_gate(self, sim):
        """The tip's filters and break are compiled (:func:`_tip_filters`); inking runs in Python in the band."""
        return _TIP_GATE, self._tip_st()

    def physics_event(self, sim) -> None:
        self._ink(sim)

    def _tip_st(self) -> np.ndarray:
        """The gate's state: [touch adr, break alpha, ink alpha, band low N, band high N, break force N | the
        break-filtered force N, the ink-filtered force N, its maximum N, broken]; the attributes below view it."""
        st = self.__dict__.get("_tip_state")
        if st is None:
            st = self._tip_state = np.zeros(_BROKEN + 1)
        return st

    tip_force_filtered = property(lambda self: float(self._tip_st()[_FILT]),
                                  lambda self, x: self._tip_st().__setitem__(_FILT, x))
    tip_force_ink = property(lambda self: float(self._tip_st()[_INK]),
                             lambda self, x: self._tip_st().__setitem__(_INK, x))
    max_tip_force = property(lambda self: float(self._tip_st()[_MAX]),
                             lambda self, x: self._tip_st().__setitem__(_MAX, x))
    broken = property(lambda self: bool(self._tip_st()[_BROKEN]),
                      lambda self, x: self._tip_st().__setitem__(_BROKEN, float(bool(x))))

    def _ink(self, sim) -> None:
        tip = self.tip_position(sim)
        if abs(tip[2] - self.board_top) > 0.002:
            return
        dx = self.dots_world[:, 0] - tip[0]
        dy = self.dots_world[:, 1] - tip[1]
        new = (dx * dx + dy * dy <= self._r2) & ~self.inked
        if new.any():
            self.inked |= new
            sim.model.geom_rgba[self.dot_geoms[new]] = _INK_RGBA

    # ------------------------------------------------------------------ state
    def tip_position(self, sim) -> np.ndarray:
        """(3,) m, world: the felt tip's lowest point when upright (the end of its axis)."""
        d = sim.data
        return d.xpos[self.marker_body] - d.xmat[self.marker_body].reshape(3, 3)[:, 2] * self.tip_end

    def tip_force(self, sim) -> float:
        """N, the tip's normal force now (touch sensor, unfiltered)."""
        return float(sim.data.sensordata[self.touch])

    def inked_fraction(self) -> float:
        return float(self.inked.mean())

    def object_state(self, sim) -> np.ndarray:
        s = np.empty(OBJECT_STATE_DIM)
        s[MARKER_DATUM] = sim.data.xpos[self.marker_body]
        s[TIP_POS] = self.tip_position(sim)
        s[PATH_KEY_XY] = self.key_world.reshape(-1)
        s[INKED_FRACTION] = self.inked_fraction()
        return s

    def success(self, sim) -> bool:
        return self.inked_fraction() >= self.p["inked_fraction"] and not self.broken

    def failure(self, sim) -> str | None:
        if self.broken:
            return f"broken tip: pressed with {self.max_tip_force:.1f} N > {self.p['break_force_n']:.0f} N"
        return None


_FILT, _INK, _MAX, _BROKEN = 6, 7, 8, 9   # the mutable part of Draw._tip_st


@njit(cache=True)
def _tip_filters(sensordata, st):
    """One physics step of the tip's filters and break (``st`` of ``Draw._tip_st``); 1 while ink flows.

    Felt responds to pressure held for a while, not to a 2 ms contact impulse (the caged marker rattles a little
    as it drags, and touching down is an impact): ink flows while the force low-passed at INK_FILTER_HZ (the F/T
    sensor's 20 Hz) is inside the band; the tip breaks when the force low-passed at BREAK_FILTER_HZ (first
    order, time constant 32 ms) exceeds break_force_n."""
    f = sensordata[int(st[0])]
    if f <= 0.0 and st[_FILT] < 1e-3 and st[_INK] < 1e-3:
        return 0
    st[_INK] += st[2] * (f - st[_INK])
    st[_FILT] += st[1] * (f - st[_FILT])
    if st[_FILT] > st[_MAX]:
        st[_MAX] = st[_FILT]
        if st[_MAX] > st[5]:
            st[_BROKEN] = 1.0
    return 1 if st[3] <= st[_INK] <= st[4] else 0


@cfunc(kernels.GATE_SIG, cache=True)
def _tip_filters_c(st, n_st, qpos, nq, sensordata, nsensor, eq_active, neq, xpos, xmat, nbody):
    return _tip_filters(carray(sensordata, nsensor), carray(st, n_st))


_TIP_GATE = kernels.gate_function(_tip_filters_c)
