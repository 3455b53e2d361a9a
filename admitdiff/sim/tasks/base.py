"""Task framework: a task adds objects to the scene, randomizes them, and says when it has succeeded.

A task is configured by ``conf/task/<name>.yaml`` (validated by :class:`TaskConfig`) and implemented by a
:class:`Task` subclass registered with :func:`register`. :class:`TaskSim` is a :class:`RobotSim` whose
scene includes the task, and whose every physics step runs the task's ``physics_hook`` (latches,
erasing, ink), so demonstrators, the TorchRL env and teleoperation all see the same world.

Randomization (``Task.reset``) draws from the ranges in the YAML. Object poses are visible to the policy
(in images and, in low-dimensional mode, ``object_state``); the *hidden* parameters (kinematic errors
such as a board height offset, friction, surface stiffness) are not in any observation, so a
position-only policy meets them as excess force or lost contact, which is what force control fixes.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import mujoco
import numpy as np
import yaml

from admitdiff import keys
from admitdiff.errors import UserError, one_line
from admitdiff.sim import kernels
from admitdiff.sim.robot import RobotConfig
from admitdiff.sim.scene import SceneConfig
from admitdiff.sim.simulator import RobotSim

CONF_DIR = Path(__file__).resolve().parents[3] / "conf" / "task"


@dataclass
class TaskConfig:
    """Values of one task, from ``conf/task/<name>.yaml``. Checked on construction, naming the bad field."""

    name: str
    episode_seconds: float                       # s, time limit of an episode
    admittance: dict[str, Any]                   # AdmittanceConfig fields: mass, damping, stiffness, limits
    randomization: dict[str, list[float]] = field(default_factory=dict)  # param -> [low, high]
    cameras: list[str] = field(default_factory=lambda: ["global"])
    image_size: int = 96
    params: dict[str, Any] = field(default_factory=dict)  # task-specific fixed values (sizes, thresholds)

    def __post_init__(self) -> None:
        if self.name not in keys.TASKS:
            raise ValueError(f"TaskConfig.name: unknown task {self.name!r}; choices are {list(keys.TASKS)}")
        if not (0 < float(self.episode_seconds) <= 600):
            raise ValueError(f"TaskConfig.episode_seconds must be in (0, 600] s, got {self.episode_seconds}")
        for k, v in self.randomization.items():
            if not (isinstance(v, (list, tuple)) and len(v) == 2 and float(v[0]) <= float(v[1])):
                raise ValueError(f"TaskConfig.randomization.{k} must be [low, high] with low <= high, got {v!r}")
        for c in self.cameras:
            if c not in keys.CAMERAS:
                raise ValueError(f"TaskConfig.cameras: unknown camera {c!r}; choices are {list(keys.CAMERAS)}")
        from admitdiff.control.admittance import AdmittanceConfig

        try:
            AdmittanceConfig.from_dict(self.admittance)
        except (TypeError, ValueError) as e:
            raise ValueError(f"TaskConfig.admittance ({self.name}): {e}") from e

    @classmethod
    def load(cls, name: str, path: str | Path | None = None, **overrides: Any) -> "TaskConfig":
        """Read ``conf/task/<name>.yaml`` (or ``path``); a bad file or field raises :class:`UserError` naming
        the file and the field."""
        if name not in keys.TASKS:
            raise UserError(f"unknown task {name!r}; choices are {list(keys.TASKS)}")
        path = Path(path) if path else CONF_DIR / f"{name}.yaml"
        if not path.is_file():
            raise UserError(f"task config {path} not found")
        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as e:
            raise UserError(f"{path}: not valid YAML ({one_line(e)})") from e
        if not isinstance(raw, dict):
            raise UserError(f"{path}: expected a mapping of fields, got {type(raw).__name__}")
        unknown = set(raw) - {f.name for f in cls.__dataclass_fields__.values()}
        if unknown:
            raise UserError(f"{path}: unknown field(s) {sorted(unknown)}")
        raw.update(overrides)
        raw.setdefault("name", name)
        try:
            return cls(**raw)
        except (TypeError, ValueError) as e:
            raise UserError(f"{path}: {e}") from e

    def admittance_config(self):
        from admitdiff.control.admittance import AdmittanceConfig

        return AdmittanceConfig.from_dict(self.admittance)

    def sample(self, rng: np.random.Generator) -> dict[str, float]:
        """One draw of every randomized parameter (uniform in its range)."""
        return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in sorted(self.randomization.items())}


def load_task_config(name: str, path: str | Path | None = None) -> TaskConfig:
    """:meth:`TaskConfig.load` plus the task's own check of its ``params`` (no MuJoCo model is built), so a
    command can refuse a bad task YAML before it writes anything."""
    cfg = TaskConfig.load(name, path)
    try:
        task_class(name)(cfg)
    except (TypeError, ValueError) as e:
        raise UserError(f"{path or CONF_DIR / f'{name}.yaml'}: {e}") from e
    return cfg


class Task(ABC):
    """One manipulation task. Subclasses set ``name`` and ``object_state_dim`` and implement the hooks."""

    name: ClassVar[str]
    object_state_dim: ClassVar[int]
    # the outcome (keys.OUTCOMES) of an episode that ``failure`` ends; None: the task has no such failure
    failure_outcome: ClassVar[str | None] = None
    # how far an episode got: the object_state index of a coordinate that grows as the task is done (None:
    # none), and whether it is a share of discrete marks (erased cells, inked dots: in [0, 1]) rather than a
    # continuous coordinate (m, rad) that also says when the tool moves (``rollout.progress_index``)
    progress_index: ClassVar[int | None] = None
    progress_is_share: ClassVar[bool] = False

    def __init__(self, cfg: TaskConfig):
        self.cfg = cfg
        self.params: dict[str, float] = {}

    # scene
    @abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add the task's bodies, joints, geoms and sites to the scene spec."""

    def bind(self, sim: "TaskSim") -> None:
        """Look up ids in the compiled model (called once after compilation)."""

    # episode
    @abstractmethod
    def reset(self, sim: "TaskSim", rng: np.random.Generator) -> dict[str, float]:
        """Randomize the world and put the robot at its start; return the drawn parameters."""

    def physics_hook(self, sim: "TaskSim") -> None:
        """Called after every physics step (500 Hz). Keep it cheap."""

    def physics_gate(self, sim: "TaskSim") -> tuple | None:
        """The hook's compiled part, for ``TaskSim.run_segment``'s compiled loop: (gate, state), a
        ``sim.kernels.gate_function`` doing the hook's per-step arithmetic on ``state`` (float64 array) and the
        MjData arrays, returning 1 when :meth:`physics_event` must run now. ``physics_hook`` is that gate then
        that event, so both paths compute the same. None: the hook (if any) runs whole after every step."""
        return None

    def physics_event(self, sim: "TaskSim") -> None:
        """The hook's Python part, run after a physics step whose gate (:meth:`physics_gate`) returned 1."""

    @abstractmethod
    def object_state(self, sim: "TaskSim") -> np.ndarray:
        """(object_state_dim,) low-dimensional object state (visible quantities only)."""

    @abstractmethod
    def success(self, sim: "TaskSim") -> bool:
        """The task's success predicate."""

    def failure(self, sim: "TaskSim") -> str | None:
        """A reason the episode has failed beyond recovery (jam, broken tip), or None."""
        return None


_REGISTRY: dict[str, type[Task]] = {}


def register(cls: type[Task]) -> type[Task]:
    _REGISTRY[cls.name] = cls
    return cls


def task_class(name: str) -> type[Task]:
    if name not in keys.TASKS:
        raise ValueError(f"unknown task {name!r}; choices are {list(keys.TASKS)}")
    import admitdiff.sim.tasks  # noqa: F401  (registers the implemented tasks)

    if name not in _REGISTRY:
        raise NotImplementedError(f"task {name!r} is not implemented yet; implemented: {sorted(_REGISTRY)}")
    return _REGISTRY[name]


class TaskSim(RobotSim):
    """RobotSim with a task in its scene. ``step`` runs the task's physics hook after each physics step."""

    def __init__(self, task: str | Task, cfg: TaskConfig | None = None, *, render: bool = True,
                 image_size: int | None = None, cameras: tuple[str, ...] | None = None,
                 robot_cfg: RobotConfig | None = None):
        if isinstance(task, str):
            cfg = cfg or TaskConfig.load(task)
            task = task_class(task)(cfg)
        self.task = task
        tc = task.cfg
        scene = SceneConfig(image_size=image_size or tc.image_size,
                            cameras=tuple(cameras if cameras is not None else tc.cameras),
                            extras=[task.build])
        super().__init__(scene, robot_cfg, render=render)
        self.task.bind(self)
        self.time_limit = float(tc.episode_seconds)

    def step(self, n: int = 1) -> None:
        r, m, d, hook = self.robot, self.model, self.data, self.task.physics_hook
        dt = m.opt.timestep
        for _ in range(n):
            r.control_step(dt)
            mujoco.mj_step(m, d)
            r.update_wrench_filter(dt)
            hook(self)

    def _physics_gate(self) -> tuple:
        """The task's gate; a task without a hook needs none, a hook without a gate runs after every step."""
        t = self.task
        gate = t.physics_gate(self)
        if gate is not None:
            self._event = t.physics_event
            return gate
        if type(t).physics_hook is Task.physics_hook:
            return super()._physics_gate()
        self._event = t.physics_hook
        return kernels.gate_function_every_step(), self._NO_STATE

    def _physics_event(self) -> None:
        self._event(self)

    def reset(self, seed: int | None = None, rng: np.random.Generator | None = None) -> dict[str, float]:
        rng = rng if rng is not None else np.random.default_rng(seed)
        self.reset_home()
        params = self.task.reset(self, rng)
        self.task.params = params
        return params

    @property
    def task_name(self) -> str:
        return self.task.name

    def object_state(self) -> np.ndarray:
        return np.asarray(self.task.object_state(self), dtype=np.float64)

    def success(self) -> bool:
        return bool(self.task.success(self))

    def failure(self) -> str | None:
        return self.task.failure(self)
