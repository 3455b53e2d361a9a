"""The chunk-execution transform: a (Ta, 28) chunk in, Ta policy steps of 500 Hz execution out.

Every chunk in admitdiff is executed here: the evaluation's policies, the scripted demonstrators and
teleoperation (Ta = 1, one reactive decision per step) and the robosuite wrappers all step a
``TransformedEnv(base_env, ChunkExecution(...))``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.transforms import MultiAction

from admitdiff import keys
from admitdiff.envs.base import TRACE_KEYS, ExecutionEnv
from admitdiff.sim.executor import MODES

TRACE_VALID = "trace_valid"   # (Ta * n_sub,) bool: the physics steps of the chunk that were executed
CHUNK_VALID = "chunk_valid"   # (Ta,) bool: the policy steps of the chunk that were executed


class ChunkExecution(MultiAction):
    """Execute a chunk of Ta action points, one 10 Hz policy step each, on an :class:`ExecutionEnv`.

    The policy writes ``action`` of shape (Ta, 28) = Ta points [pos 3 | rot6d 6 | fingers 16 | F_d 3]
    (world frame, SI units, FORCE SIGN of ``admitdiff.keys``), 0.1 s apart. The transform (a
    ``MultiAction``: its action and reward specs, reset and skip handling) steps the base env once per
    point; each parent step interpolates from the previous point to this one (interp1d for position,
    fingers and F_d, Slerp for rotation) and runs 50 physics steps of the executor (``sim.executor``) in
    the transform's ``mode``.

    Keyword Args:
        mode (str): ``"admittance"`` (the paper's method: the arm tracks the compliant point of eq. 7
            against the live F/T reading) or ``"position"`` (the "w/o FC" ablation and the DP / CP
            baselines: the arm tracks the interpolated pose, F_d is ignored). The transform is the one
            place the mode is set; it is handed to the env's executor when the transform is attached.
        action_horizon (int): Ta, the number of points in every chunk. A chunk of another length is
            refused (the policy export's ``action_horizon`` is the one place Ta is set).

    The output (``("next", ...)``) stacks every executed step's observation along a new dim of size Ta
    (as MultiAction's ``stack_observations``), so the policy reads its observation window (the last To
    entries) from the env's own output, and metrics read every step:

    - each observation key ``k`` of the parent: shape (Ta, *spec(k).shape). After ``reset`` all Ta
      entries hold the reset observation (the window is padded with the first observation, as the
      policy facade's queue is). When the episode ends inside the chunk, the entries after the last
      executed step repeat it;
    - the 500 Hz trace keys (measured / desired force, desired / commanded / actual position): the
      chunk's physics steps concatenated, (Ta * n_sub, 3), zero after the last executed step;
    - ``chunk_valid`` (Ta,) and ``trace_valid`` (Ta * n_sub,): which entries were executed.

    The reward is the sum over the executed steps; done / terminated / truncated are those of the last
    executed step.

    .. note:: It must be the first transform on its env (transforms after it run once per chunk). The first
        Ta - 1 points are stepped by the base env's own ``_step`` and the outputs stacked here: the steps
        MultiAction's loop takes, without TorchRL's per-step wrapper, which cost ~1 ms per point (0.1-0.2
        of the env's throughput).

    .. note:: The parent must be one unbatched :class:`~admitdiff.envs.base.ExecutionEnv`. To run several
        envs, put ``TransformedEnv(env, ChunkExecution(...))`` in each worker of a ``ParallelEnv``: one
        inter-process round trip per chunk, and a policy that is batched across the workers.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from admitdiff.envs.base import AdmitDiffEnv
        >>> env = TransformedEnv(AdmitDiffEnv("drawer", low_dim=True, seed=0),
        ...                      ChunkExecution(mode="admittance", action_horizon=8))
        >>> td = env.reset()
        >>> td["action"] = env.action_spec.zero()            # (8, 28); a policy writes its chunk here
        >>> td["action"][:] = torch.as_tensor(env.base_env.executor.current_point())  # hold still
        >>> out = env.step(td)["next"]
        >>> out["trace_force"].shape, out["ee_pos"].shape
        (torch.Size([400, 3]), torch.Size([8, 3]))
    """

    def __init__(self, *, mode: str, action_horizon: int):
        if mode not in MODES:
            raise ValueError(f"unknown execution mode {mode!r}; choices are {list(MODES)}")
        if isinstance(action_horizon, bool) or int(action_horizon) != action_horizon or action_horizon < 1:
            raise ValueError(f"action_horizon must be an int >= 1, got {action_horizon!r}")
        super().__init__(dim=1, stack_rewards=False, stack_observations=True, reward_aggregation="sum")
        self.mode = mode
        self.action_horizon = int(action_horizon)

    # ---- attachment ----------------------------------------------------------------------------------
    def set_container(self, container) -> None:
        super().set_container(container)
        base = self._base()
        if not isinstance(base, ExecutionEnv):
            raise TypeError(f"ChunkExecution needs an admitdiff ExecutionEnv, got {type(base).__name__}")
        if base.batch_size != torch.Size([]):
            raise TypeError("ChunkExecution needs an unbatched env (batch_size []); run several envs as a "
                            "ParallelEnv of TransformedEnv(env, ChunkExecution(...)) workers")
        base.set_execution_mode(self.mode)

    def _base(self) -> ExecutionEnv:
        c = self.parent if self.parent is not None else self.container
        return c.base_env if hasattr(c, "base_env") else c

    @property
    def _n_sub(self) -> int:
        return self._base().substeps

    # ---- stepping ------------------------------------------------------------------------------------
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        chunk = tensordict.get("action")
        ta = self.action_horizon
        if tuple(chunk.shape) != (ta, keys.ACTION_DIM):
            raise ValueError(f"ChunkExecution(action_horizon={ta}) expects an action chunk of shape "
                             f"({ta}, {keys.ACTION_DIM}), got {tuple(chunk.shape)}")
        if not bool(torch.isfinite(chunk).all()):
            raise ValueError("action chunk contains NaN/inf; refused before any physics step")
        before = getattr(self.parent, "transform", None)   # the parent = the base env + the transforms before
        if before is None or len(getattr(before, "transforms", [before])):
            raise TypeError("ChunkExecution must be the first transform on its env: a transform before it would "
                            "have to see every point, and the chunk's points are stepped by the base env itself")
        return self._run_points(tensordict, chunk)

    def _run_points(self, tensordict: TensorDictBase, chunk: torch.Tensor) -> TensorDictBase:
        """Points 0 .. Ta - 2 through the base env, stopping at a done; the last point is left to the
        TransformedEnv's own step (or skipped, with this chunk's output written, when the episode ended)."""
        base = self._base()
        self._steps = steps = []
        for point in chunk[:-1]:
            steps.append(base._step(tensordict.empty().set("action", point)))
            if bool(steps[-1].get("done")):
                out = tensordict.set("_step", torch.zeros((), dtype=torch.bool))
                return out.update(self._chunk_output(steps))   # TransformedEnv copies these as "next"
        return tensordict.set("action", chunk[-1])

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        steps, self._steps = self._steps + [next_tensordict], None
        return next_tensordict.update(self._chunk_output(steps))

    def _chunk_output(self, steps: list[TensorDictBase]) -> TensorDictBase:
        """The k <= Ta executed steps' outputs -> one chunk output: observations stacked to (Ta, ...) (the
        last one repeated), traces (Ta * n_sub, 3) (zeros after), the summed reward, the last step's done."""
        stacked = torch.stack([s.select(*self._base().observation_keys) for s in steps]).to_tensordict()
        stacked.batch_size = torch.Size([])                # (k, ...) tensors in a batch-[] TensorDict
        out = self._fixed_shapes(stacked, len(steps))
        last = steps[-1]
        for key in ("done", "terminated", "truncated"):
            out.set(key, last.get(key))
        out.set("reward", torch.stack([s.get("reward") for s in steps]).sum(0))
        return out

    def _fixed_shapes(self, td: TensorDictBase, k: int) -> TensorDictBase:
        """Stacked observations of k <= Ta executed steps -> the declared (Ta, ...) shapes."""
        ta, n_sub = self.action_horizon, self._n_sub
        for key in self._base().observation_keys:
            x = td.get(key)[:k]
            if key in TRACE_KEYS:                       # (k, n_sub, 3) -> (Ta * n_sub, 3), zero-padded
                full = x.new_zeros(ta * n_sub, 3)
                full[: k * n_sub] = x.reshape(-1, 3)
            else:                                       # (k, ...) -> (Ta, ...), the last step repeated
                full = torch.cat([x, x[-1:].expand(ta - k, *x.shape[1:])]) if k < ta else x
            td.set(key, full)
        valid = torch.arange(ta) < k
        td.set(CHUNK_VALID, valid)
        td.set(TRACE_VALID, valid.repeat_interleave(n_sub))
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        ta, n_sub = self.action_horizon, self._n_sub
        for key in self._base().observation_keys:
            x = tensordict_reset.get(key)
            if key in TRACE_KEYS:
                tensordict_reset.set(key, x.new_zeros(ta * n_sub, 3))
            else:
                tensordict_reset.set(key, x.unsqueeze(0).expand(ta, *x.shape).clone())
        tensordict_reset.set(CHUNK_VALID, torch.zeros(ta, dtype=torch.bool))
        tensordict_reset.set(TRACE_VALID, torch.zeros(ta * n_sub, dtype=torch.bool))
        return tensordict_reset

    # ---- specs ---------------------------------------------------------------------------------------
    def transform_output_spec(self, output_spec: Composite) -> Composite:
        ta, n_sub = self.action_horizon, self._n_sub
        obs = output_spec["full_observation_spec"]
        for key in list(obs.keys(True, True)):
            spec = obs[key]
            if key in TRACE_KEYS:
                obs[key] = Unbounded(shape=(ta * n_sub, 3), dtype=spec.dtype)
            else:
                obs[key] = spec.unsqueeze(0).expand(ta, *spec.shape).clone()
        obs[CHUNK_VALID] = Bounded(low=0, high=1, shape=(ta,), dtype=torch.bool)
        obs[TRACE_VALID] = Bounded(low=0, high=1, shape=(ta * n_sub,), dtype=torch.bool)
        output_spec["full_observation_spec"] = obs
        return output_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        # MultiAction declares a dynamic chunk length; ours is fixed: (action_horizon, 28)
        action = input_spec["full_action_spec"]["action"].clone()
        input_spec["full_action_spec"]["action"] = action.unsqueeze(0).expand(self.action_horizon, *action.shape)
        return input_spec
