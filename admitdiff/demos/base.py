"""Scripted compliant demonstrators: state machines that emit one action point per 10 Hz step and execute it
through the shared :class:`~admitdiff.sim.executor.Executor` in admittance mode (paper eq. 7), as a
teleoperator's commands would be.

A demonstrator walks through phases (canonically reach, grasp/hook, contact, manipulate, release; each task
names its own). Free-space motion is queued as smooth segments; contact phases are reactive, one decision per
policy step from the current observation (guarded moves stop on the measured force, pressing stops on the
visible handle angle). During contact the demonstrator sets F_d in the point, so it regulates force through
the admittance law rather than by position alone.

Variation as in human demonstrations (:class:`DemoNoise`): waypoint offsets, per-segment duration factors,
pauses at phase changes, a per-episode factor on the desired forces and small finger-posture offsets. The
world is randomized by the task from ``seed``; the demonstrator's noise comes from a separate stream
(``np.random.default_rng([seed, DEMO_STREAM])``), so the same seed gives the same world and the same demo.

Demonstrators read only what a teleoperator perceives: the observation (pose, fingers, filtered wrench,
``object_state``) and the task's nominal design (``task.p``: handle sizes, travel). They never read hidden
parameters (friction, spring stiffness, height errors).

Labels (architecture "Labels", per step t, see docs/tasks.md):
    pose   = the EE pose REACHED at the end of step t (measured ft_site position + rotation6d, world);
    fingers = the finger targets commanded for step t;
    force  = the low-pass filtered measured force at the end of step t, world frame, FORCE SIGN of
             ``admitdiff.keys`` (BY the environment ON the hand).
Observations at step t are taken before the step is executed.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import mujoco
import numpy as np
import torch

from admitdiff import geometry_np as gnp
from admitdiff import keys

# ---- extra per-step keys of a demonstration (besides the observation keys and keys.ACTION) -------------
DEMO_POINT = "demo_point"        # (T, 28) the demonstrator's commanded point [p_d | R_d | fingers | F_d]
DEMO_GAINS = "demo_gains"        # (T, 9) admittance gains per axis: M (kg) x,y,z | B (N s/m) | K (N/m)
DEMO_PHASE = "demo_phase"        # (T,) int64, index into the demonstrator's ``phase_names``
TRACE_LIMITS = keys.TRACE_LIMITS  # (T, 4) int64, substeps each safety limit acted, in LIMIT_NAMES order
LIMIT_NAMES = keys.LIMIT_NAMES
TRACE_KEYS = (keys.TRACE_FORCE, keys.TRACE_FORCE_DESIRED, keys.TRACE_POS_CMD, keys.TRACE_POS_DESIRED,
              keys.TRACE_POS)       # each (T, n_sub, 3), world frame (StepTrace fields)

PHASES = ("reach", "grasp", "contact", "manipulate", "release")  # canonical order
DEMO_STREAM = 7919                 # second seed word of the demonstrator's noise stream
UNSTABLE_FORCE_N = 500.0           # a wrist force this large means the simulation blew up: stop, mark failed
LABEL_CONVENTION = ("pose: EE (ft_site) pose reached at the end of the step, world; fingers: commanded "
                    "targets; force: filtered measured force at the end of the step, world, BY env ON hand")


@dataclass
class DemoNoise:
    """How much a demonstration varies. Lengths m, times s, angles rad; ranges are uniform [low, high]."""

    pos_std_m: float = 0.004                     # per-axis offset of free-space waypoints (approach points)
    align_std_m: float = 0.001                   # per-axis offset of the final alignment before contact
    time_scale: tuple[float, float] = (0.85, 1.2)  # factor on each segment's duration and on speeds (1/x)
    pause_s: tuple[float, float] = (0.0, 0.3)    # pause at each phase change
    force_scale: tuple[float, float] = (0.9, 1.1)  # per-episode factor on the desired contact forces
    finger_std_rad: float = 0.02                 # per-episode offset of each finger posture joint

    def __post_init__(self) -> None:
        for name in ("pos_std_m", "align_std_m", "finger_std_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"DemoNoise.{name} must be finite and >= 0, got {v!r}")
        for name, positive in (("time_scale", True), ("pause_s", False), ("force_scale", True)):
            lo, hi = (float(x) for x in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi and (lo > 0 if positive else lo >= 0)):
                raise ValueError(f"DemoNoise.{name} must be [low, high] with {'0 <' if positive else '0 <='} "
                                 f"low <= high, got {getattr(self, name)!r}")
            setattr(self, name, (lo, hi))

    @classmethod
    def none(cls) -> "DemoNoise":
        """No variation at all: the nominal script (tests, debugging)."""
        return cls(0.0, 0.0, (1.0, 1.0), (0.0, 0.0), (1.0, 1.0), 0.0)


def quat_to_r6(q: np.ndarray) -> np.ndarray:
    """(4,) wxyz -> (6,) rotation6d (first two columns of R), numpy float64."""
    return gnp.quat_to_rotation6d(np.asarray(q, dtype=np.float64))


def mat_to_r6(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (6,) rotation6d (its first two columns), numpy float64."""
    return gnp.matrix_to_rotation6d(np.asarray(R, dtype=np.float64))


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Shortest-arc slerp (4,) from ``q0`` (s = 0) to ``q1`` (s = 1), canonical sign."""
    return gnp.quat_slerp(np.asarray(q0, dtype=np.float64), np.asarray(q1, dtype=np.float64), float(s))


def palm_bounds(sim) -> tuple[np.ndarray, np.ndarray]:
    """(lo (3,), hi (3,)) m: bounding box of the palm's collision boxes in the ``ft_site`` frame.

    The palm faces EE +z, so ``hi[2]`` is the depth of the palm's contact face below the sensor and
    ``lo[0]`` its rear (wrist-side) edge. Computed from the compiled model, so it follows the scene.
    """
    m, d = sim.model, sim.data
    palm = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "palm")
    site = sim.robot.site
    R_s, p_s = d.site_xmat[site].reshape(3, 3), d.site_xpos[site]
    pts = []
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])  # (8, 3)
    for g in np.flatnonzero((m.geom_bodyid == palm) & (m.geom_contype > 0)):
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            corners = d.geom_xpos[g] + (signs * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T  # (8, 3) world
            pts.append((corners - p_s) @ R_s)                                                     # site frame
    if not pts:
        raise RuntimeError("palm_bounds: the palm has no collision boxes")
    pts = np.concatenate(pts)
    return pts.min(0), pts.max(0)


class Demonstrator(ABC):
    """A task's scripted demonstrator. Subclasses set the class attributes and implement ``begin``/``update``.

    ``force_phase``/``force_axis`` name where the steady contact force is measured (reports, docs/tasks.md).
    """

    task_name: ClassVar[str]
    phase_names: ClassVar[tuple[str, ...]] = PHASES
    force_phase: ClassVar[str] = "manipulate"
    force_axis: ClassVar[int] = 2

    def __init__(self, sim, rng: np.random.Generator, noise: DemoNoise | None = None):
        if sim.task_name != self.task_name:
            raise ValueError(f"{type(self).__name__} demonstrates {self.task_name!r}, got a sim of task {sim.task_name!r}")
        self.sim, self.task, self.rng = sim, getattr(sim, "task", None), rng
        self.noise = noise if noise is not None else DemoNoise()
        self.force_scale = float(rng.uniform(*self.noise.force_scale))
        self.done = False
        self.phase = self.phase_names[0]
        self.notes: dict[str, Any] = {}          # what the demonstrator detected (contact heights, ...)
        self._queue: deque[tuple[np.ndarray, int]] = deque()   # (point (28,), phase index when queued)
        self.last_phase = 0                                     # phase index of the point act() returned last
        self.pos = self.quat = self.fingers = self.force = None  # the last queued point's parts

    # ------------------------------------------------------------------ driver
    def start(self, obs: dict[str, np.ndarray], point: np.ndarray) -> None:
        """Begin from ``point`` (28,), the point the executor currently holds."""
        self.pos = point[keys.ACTION_POS].copy()
        self.quat = gnp.rotation6d_to_quat(np.asarray(point[keys.ACTION_ROT6D], dtype=np.float64))
        self.fingers = point[keys.ACTION_FINGERS].copy()
        self.force = point[keys.ACTION_FORCE].copy()
        self.begin(obs)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray | None:
        """The next commanded point (28,), or None once the demonstration is over."""
        for _ in range(1000):
            if self._queue:
                point, self.last_phase = self._queue.popleft()
                return point
            if self.done:
                return None
            self.update(obs)
        raise RuntimeError(f"{type(self).__name__}.update queued nothing in phase {self.phase!r} (1000 calls)")

    @property
    def phase_index(self) -> int:
        return self.phase_names.index(self.phase)

    # ------------------------------------------------------------------ to implement
    @abstractmethod
    def begin(self, obs: dict[str, np.ndarray]) -> None:
        """Plan the first phase (queue the reach)."""

    @abstractmethod
    def update(self, obs: dict[str, np.ndarray]) -> None:
        """Called when the queue is empty: queue points, change phase, or set ``done``."""

    # ------------------------------------------------------------------ primitives
    def set_phase(self, name: str, pause: bool = True) -> None:
        if name not in self.phase_names:
            raise ValueError(f"unknown phase {name!r}; {type(self).__name__} has {list(self.phase_names)}")
        self.phase = name
        if pause:
            self.hold(float(self.rng.uniform(*self.noise.pause_s)))

    def time_factor(self) -> float:
        return float(self.rng.uniform(*self.noise.time_scale))

    def offset(self, std: float) -> np.ndarray:
        """(3,) waypoint offset, m: normal per axis, clipped at 2 std (a teleoperator does not miss by more)."""
        if std <= 0:
            return np.zeros(3)
        return np.clip(self.rng.normal(0.0, std, 3), -2 * std, 2 * std)

    def posture(self, q: np.ndarray) -> np.ndarray:
        """Finger posture (16,) rad plus fresh per-joint offsets; call once per posture per episode."""
        q = np.asarray(q, float)
        std = self.noise.finger_std_rad
        return q + (np.clip(self.rng.normal(0.0, std, q.shape), -2 * std, 2 * std) if std > 0 else 0.0)

    def point(self) -> np.ndarray:
        a = np.zeros(keys.ACTION_DIM)
        a[keys.ACTION_POS] = self.pos
        a[keys.ACTION_ROT6D] = quat_to_r6(self.quat)
        a[keys.ACTION_FINGERS] = self.fingers
        a[keys.ACTION_FORCE] = self.force
        return a

    def step_to(self, pos=None, quat=None, fingers=None, force=None) -> None:
        """Queue one point (one policy step) with the given parts; the others stay as they are."""
        if pos is not None:
            self.pos = np.asarray(pos, float).copy()
        if quat is not None:
            self.quat = np.asarray(quat, float) / np.linalg.norm(quat)
        if fingers is not None:
            self.fingers = np.asarray(fingers, float).copy()
        if force is not None:
            self.force = np.asarray(force, float).copy()
        self._enqueue()

    def _enqueue(self) -> None:
        self._queue.append((self.point(), self.phase_index))

    def move(self, duration: float, pos=None, quat=None, fingers=None, force=None, *, noisy_time: bool = True) -> None:
        """Queue a smooth segment (smoothstep 3s² − 2s³ in time) to the given parts over ``duration`` s.

        Position, fingers and force interpolate linearly in the profile, rotation by slerp; the executor
        then interpolates between consecutive points at 500 Hz.
        """
        duration *= self.time_factor() if noisy_time else 1.0
        n = max(1, round(duration / keys.POLICY_DT))
        p0, q0, f0, F0 = self.pos, self.quat, self.fingers, self.force
        p1 = p0 if pos is None else np.asarray(pos, float)
        q1 = q0 if quat is None else np.asarray(quat, float)
        f1 = f0 if fingers is None else np.asarray(fingers, float)
        F1 = F0 if force is None else np.asarray(force, float)
        for k in range(1, n + 1):
            s = k / n
            s = s * s * (3.0 - 2.0 * s)
            self.pos, self.fingers, self.force = p0 + s * (p1 - p0), f0 + s * (f1 - f0), F0 + s * (F1 - F0)
            self.quat = _slerp(q0, q1, s) if quat is not None else q0
            self._enqueue()
        self.pos, self.quat, self.fingers, self.force = p1.copy(), q1.copy(), f1.copy(), F1.copy()

    def hold(self, duration: float) -> None:
        """Queue ``duration`` s (rounded to policy steps) of the current point."""
        for _ in range(round(duration / keys.POLICY_DT)):
            self._enqueue()


# ---------------------------------------------------------------------------------------------------------
# episodes

@dataclass
class EpisodeRecord:
    """One demonstration. ``steps``: key -> numpy array with leading T (key names from ``keys`` and above);
    ``meta``: plain dict with the fields of ``admitdiff.data.EpisodeMeta`` (seed, success, task, rate_hz,
    params, info), so ``EpisodeMeta(**record.meta)`` works."""

    steps: dict[str, np.ndarray]
    meta: dict[str, Any]

    @property
    def n_steps(self) -> int:
        return int(self.steps[keys.ACTION].shape[0])

    @property
    def success(self) -> bool:
        return bool(self.meta["success"])

    @property
    def duration_s(self) -> float:
        return self.n_steps * keys.POLICY_DT

    def phase_mask(self, phase: str) -> np.ndarray:
        names = self.meta["info"]["phases"]
        if phase not in names:
            raise ValueError(f"unknown phase {phase!r}; this demonstration has {names}")
        return self.steps[DEMO_PHASE] == names.index(phase)


DEMO_OBS_KEYS = (keys.EE_POS, keys.EE_ROT6D, keys.FINGERS, keys.WRENCH, keys.WRENCH_EE, keys.OBJECT_STATE)


def demo_env(sim, mode: str = "admittance", max_seconds: float | None = None, admittance_overrides: dict | None = None):
    """The execution path of demonstrations over a built ``TaskSim`` (or ``RobosuiteSim``):
    ``TransformedEnv(AdmitDiffEnv, ChunkExecution(action_horizon=1))`` (``RobosuiteEnv`` for a robosuite
    task): one reactive decision per 10 Hz step, run to the demonstrator's end (no termination on success).
    ``admittance_overrides``: fields of the task's admittance config to replace (as ``admitdiff eval
    --admittance``). The env does not close ``sim`` (a collection worker reuses it)."""
    from torchrl.envs import TransformedEnv

    from admitdiff.envs.transforms import ChunkExecution

    if keys.is_robosuite(sim.task_name):
        from admitdiff.envs.robosuite_env import RobosuiteEnv

        base = RobosuiteEnv(sim.task_name, sim=sim, end_on_success=False, max_seconds=max_seconds,
                            admittance_overrides=admittance_overrides)
    else:
        from admitdiff.envs.base import AdmitDiffEnv

        base = AdmitDiffEnv(sim.task_name, sim=sim, end_on_success=False, max_seconds=max_seconds,
                            admittance_overrides=admittance_overrides)
    return TransformedEnv(base, ChunkExecution(mode=mode, action_horizon=1))


def observation(td) -> dict[str, np.ndarray]:
    """What a demonstrator (and the store) sees of the env's output ``td``: the last executed step of
    keys.EE_POS, EE_ROT6D, FINGERS, WRENCH, WRENCH_EE, OBJECT_STATE (+ camera images uint8 (C, H, W))."""
    present = set(td.keys())
    names = DEMO_OBS_KEYS + tuple(k for k in keys.CAMERA_KEYS.values() if k in present)
    return {k: td.get(k)[-1].numpy() for k in names}


def demo_class(task_name: str) -> type[Demonstrator]:
    from admitdiff.demos import DEMONSTRATORS  # registry lives in the package (imports every demo module)

    if task_name not in DEMONSTRATORS:
        if task_name in keys.ALL_TASKS:
            raise NotImplementedError(f"no demonstrator for task {task_name!r} yet; available: {sorted(DEMONSTRATORS)}")
        raise ValueError(f"unknown task {task_name!r}; choices are {list(keys.ALL_TASKS)} "
                         f"(demonstrators exist for {sorted(DEMONSTRATORS)})")
    return DEMONSTRATORS[task_name]


def make_sim(task_name: str, render: bool = False, **kw):
    """A TaskSim for ``task_name`` (no cameras unless ``render``); a RobosuiteSim for a robosuite task
    (low-dimensional only)."""
    demo_class(task_name)  # fail on an unknown task before building anything
    if keys.is_robosuite(task_name):
        if render:
            raise ValueError(f"{task_name}: robosuite tasks are collected without cameras here (low-dimensional)")
        from admitdiff.envs.robosuite_env import RobosuiteConfig, RobosuiteSim, robosuite_name

        return RobosuiteSim(RobosuiteConfig.load(robosuite_name(task_name)))
    from admitdiff.sim.tasks.base import TaskSim

    return TaskSim(task_name, render=render, cameras=None if render else (), **kw)


def run_episode(task_name: str, seed: int, *, sim=None, render: bool = False, noise: DemoNoise | None = None,
                mode: str = "admittance", max_seconds: float | None = None,
                point_hook: Callable[[int, np.ndarray, int], np.ndarray] | None = None,
                admittance_overrides: dict | None = None) -> EpisodeRecord:
    """Run one randomized scripted demonstration of ``task_name`` with world seed ``seed``.

    ``sim`` may be a reused TaskSim of the same task (it is reset here; pass ``render=True`` only if it has
    cameras). The points are executed through the one execution path (:func:`demo_env`) in ``mode``
    ('admittance' as demonstrations are; 'position' ignores F_d). The episode ends when the demonstrator is
    done, the task reports a failure, the wrist force passes ``UNSTABLE_FORCE_N`` (a numerical blow-up;
    marked failed), or after ``max_seconds`` (default: the task's ``episode_seconds``). Success is the
    task's predicate at the end.

    ``point_hook(step, point, phase)`` (optional) returns the (28,) point actually executed in place of the
    demonstrator's (``phase``: the index of its phase in ``phase_names``): a measurement's perturbation
    (``tools/contact_sensitivity.py``). The record keeps the executed point. ``admittance_overrides``: fields
    of the task's admittance config to replace (:func:`demo_env`; the record's ``info.admittance`` shows them).
    """

    cls = demo_class(task_name)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    seed = int(seed)
    if sim is None:
        sim = make_sim(task_name, render=render)
    elif sim.task_name != task_name:
        raise ValueError(f"run_episode({task_name!r}): the given sim runs task {sim.task_name!r}")
    if render and getattr(sim, "cameras", None) is None:
        raise ValueError("run_episode(render=True) needs a sim built with cameras (make_sim(task, render=True))")
    env = demo_env(sim, mode, max_seconds, admittance_overrides)
    env.base_env.seed_next_episode(seed)
    td = env.reset()
    base = env.base_env
    adm = base.executor.config
    demo = cls(sim, np.random.default_rng([seed, DEMO_STREAM]), noise)
    obs = observation(td) if render else _without_images(observation(td))
    demo.start(obs, base.executor.last_point.copy())
    rows, failure, obs = _demo_steps(env, sim, td, obs, demo, render, point_hook)
    if not rows:
        raise RuntimeError(f"{cls.__name__} produced no step")
    steps = _stack_rows(rows)
    success = bool(sim.success()) and failure is None
    info = _summary(steps, cls)
    info.update({"demonstrator": cls.__name__, "mode": mode, "failure": failure, "n_steps": len(steps[DEMO_PHASE]),
                 "duration_s": len(steps[DEMO_PHASE]) * keys.POLICY_DT, "finished": demo.done,
                 "admittance": adm.to_dict(), "noise": dataclasses.asdict(noise if noise is not None else DemoNoise()),
                 "labels": LABEL_CONVENTION, "demo_notes": _plain(demo.notes),
                 "final_object_state": _plain(obs[keys.OBJECT_STATE]), "mujoco_warnings": sim.check_warnings()})
    meta = {"seed": seed, "success": success, "task": task_name, "rate_hz": 1.0 / keys.POLICY_DT,
            "params": {k: float(v) for k, v in base.params.items()}, "info": info}
    return EpisodeRecord(steps=steps, meta=meta)


def _demo_steps(env, sim, td, obs: dict, demo, render: bool,
                point_hook) -> tuple[dict[str, list], str | None, dict]:
    """Step ``env`` with ``demo``'s points until it is done, the task fails or reports done, the wrist force
    blows up, or the time runs out; returns (the per-step rows, the failure or None, the last observation)."""
    base = env.base_env
    adm = base.executor.config
    gains = np.concatenate([np.asarray(adm.mass), np.asarray(adm.damping), np.asarray(adm.stiffness)])
    rows: dict[str, list] = {}
    failure = None
    for _ in range(base.max_steps):
        point = demo.act(obs)
        if point is None:
            break
        if point_hook is not None:
            hooked = np.asarray(point_hook(len(rows.get(DEMO_PHASE, ())), point.copy(), demo.last_phase), point.dtype)
            if hooked.shape != point.shape:
                raise ValueError(f"point_hook returned shape {hooked.shape}, expected {point.shape}")
            point = hooked
        nxt = env.step(td.set("action", torch.from_numpy(point)[None]))["next"]
        after = observation(nxt) if render else _without_images(observation(nxt))
        row = dict(obs)
        row.update({keys.ACTION: step_label(after, point), DEMO_POINT: point, DEMO_GAINS: gains,
                    DEMO_PHASE: demo.last_phase, TRACE_LIMITS: nxt.get(keys.TRACE_LIMITS)[-1].numpy()})
        row.update({k: nxt.get(k).numpy() for k in TRACE_KEYS})       # (n_sub, 3) each: Ta = 1
        for k, v in row.items():
            rows.setdefault(k, []).append(v)
        failure = sim.failure()
        peak = float(np.abs(row[keys.TRACE_FORCE]).max())
        if failure is None and not peak < UNSTABLE_FORCE_N:   # also catches NaN
            failure = f"unstable: the wrist force reached {peak:.0f} N (> {UNSTABLE_FORCE_N:.0f} N)"
        obs, td = after, nxt
        if failure is not None or bool(nxt.get("done")):
            break
    return rows, failure, obs


def _without_images(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: v for k, v in obs.items() if k in DEMO_OBS_KEYS}


def _stack_rows(rows: dict[str, list]) -> dict[str, np.ndarray]:
    steps: dict[str, np.ndarray] = {}
    for k, v in rows.items():
        arr = np.stack(v)
        if k == DEMO_PHASE or k == TRACE_LIMITS:
            arr = arr.astype(np.int64)
        elif arr.dtype != np.uint8:
            arr = arr.astype(np.float64)
        steps[k] = arr
    return steps


def _summary(steps: dict[str, np.ndarray], cls: type[Demonstrator]) -> dict[str, Any]:
    """Per-phase step counts and mean labelled force; the steady contact force of ``cls.force_phase``."""
    F = steps[keys.ACTION][:, keys.ACTION_FORCE]   # (T, 3) N, world, env on hand
    ph = steps[DEMO_PHASE]
    phase_steps, phase_force = {}, {}
    for i, name in enumerate(cls.phase_names):
        m = ph == i
        phase_steps[name] = int(m.sum())
        if m.any():
            phase_force[name] = [round(float(x), 4) for x in F[m].mean(0)]
    sel = np.flatnonzero(ph == cls.phase_names.index(cls.force_phase))
    sel = sel[3:-2] if len(sel) > 8 else sel   # skip the first 0.3 s (force building up) and the last 0.2 s
    axis = cls.force_axis
    out = {"phases": list(cls.phase_names), "phase_steps": phase_steps, "phase_force_mean_n": phase_force,
           "force_phase": cls.force_phase, "force_axis": "xyz"[axis],
           "steady_force_n": float(F[sel, axis].mean()) if len(sel) else None,
           "steady_force_std_n": float(F[sel, axis].std()) if len(sel) else None}
    return out


def _plain(x: Any) -> Any:
    """JSON-ready copy (numpy -> python)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_plain(v) for v in x.tolist()]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def step_label(after: dict[str, np.ndarray], point: np.ndarray) -> np.ndarray:
    """The action LABEL of a just-executed step (28,) from the observation ``after`` it (:func:`observation`):
    the EE pose actually reached (position + rotation6d, world), the commanded finger targets, and the
    filtered measured wrist force (world, FORCE SIGN of keys.py) at the end of the step. Shared by scripted
    and teleoperated demonstrations."""
    label = np.empty(keys.ACTION_DIM)
    label[keys.ACTION_POS] = after[keys.EE_POS]
    label[keys.ACTION_ROT6D] = after[keys.EE_ROT6D]
    label[keys.ACTION_FINGERS] = point[keys.ACTION_FINGERS]
    label[keys.ACTION_FORCE] = after[keys.WRENCH][:3]
    return label
