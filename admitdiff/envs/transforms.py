"""The chunk-execution transform: a (Ta, 28) chunk in, Ta policy steps of 500 Hz admittance execution out.

``ChunkExecution`` subclasses TorchRL's ``MultiAction``: the policy writes a chunk of Ta action points
(10 Hz, 0.1 s apart) and the transform unbinds it and steps the parent ``AdmitDiffEnv`` once per point.
Each parent step interpolates from the previous point to this one (interp1d for position, fingers and
force; Slerp for rotation) and runs the admittance law against the live F/T reading at every physics
step (``sim.executor``). The transform also owns the execution *mode* and the action horizon:

    mode="admittance"  the paper's method: the arm tracks the compliant point of eq. 7
    mode="position"    the paper's "w/o FC" ablation: the arm tracks the interpolated pose, F_d ignored

``action_horizon`` points of a longer prediction (16) are executed (8 by default): extra points are
dropped here, so a policy may hand over its whole predicted chunk. The observation is that of the last
executed step, except the 500 Hz trace keys, which hold every physics step of the chunk
(Ta * 50, 3), so metrics see all of them; ``trace_valid`` (Ta * 50,) marks the executed steps when an
episode ends inside the chunk. The reward is the sum over the executed steps.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Unbounded
from torchrl.envs.transforms import MultiAction

from admitdiff import keys
from admitdiff.envs.base import TRACE_KEYS
from admitdiff.sim.executor import MODES

TRACE_VALID = "trace_valid"


class ChunkExecution(MultiAction):
    def __init__(self, mode: str = "admittance", action_horizon: int = 8):
        if mode not in MODES:
            raise ValueError(f"unknown execution mode {mode!r}; choices are {list(MODES)}")
        if action_horizon < 1:
            raise ValueError(f"action_horizon must be >= 1, got {action_horizon}")
        super().__init__(dim=1, stack_rewards=False, stack_observations=False, reward_aggregation="sum")
        self.mode = mode
        self.action_horizon = int(action_horizon)

    def set_container(self, container) -> None:
        super().set_container(container)
        base = container.base_env if hasattr(container, "base_env") else container
        executor = getattr(base, "executor", None)
        if executor is None:
            raise TypeError(f"ChunkExecution needs an AdmitDiff-style env with an executor, got {type(base).__name__}")
        executor.mode = self.mode  # the transform decides how chunks are executed

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        chunk = tensordict.get("action")
        if chunk.dim() < 2 or chunk.shape[-1] != keys.ACTION_DIM:
            raise ValueError(f"ChunkExecution expects an action chunk (..., T, {keys.ACTION_DIM}), got {tuple(chunk.shape)}")
        if chunk.shape[-2] < self.action_horizon:
            raise ValueError(f"chunk has {chunk.shape[-2]} points, fewer than action_horizon={self.action_horizon}")
        if not bool(torch.isfinite(chunk).all()):
            raise ValueError("action chunk contains NaN/inf; refused before any physics step")
        tensordict.set("action", chunk[..., : self.action_horizon, :])
        self._base().chunk_traces = []  # the base env appends each step's traces here
        return super()._inv_call(tensordict)

    def _base(self):
        c = self.parent if self.parent is not None else self.container
        return c.base_env if hasattr(c, "base_env") else c

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict = super()._step(tensordict, next_tensordict)
        base = self._base()
        steps = base.chunk_traces or []
        base.chunk_traces = None
        n = base.executor.substeps * self.action_horizon
        for key in TRACE_KEYS:
            full = torch.zeros(n, 3, dtype=torch.float64)
            if steps:
                cat = torch.cat([s[key] for s in steps])
                full[: len(cat)] = cat
            next_tensordict.set(key, full)
        valid = torch.zeros(n, dtype=torch.bool)
        valid[: base.executor.substeps * len(steps)] = True
        next_tensordict.set(TRACE_VALID, valid)
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        n = self._base().executor.substeps * self.action_horizon
        for key in TRACE_KEYS:
            tensordict_reset.set(key, torch.zeros(n, 3, dtype=torch.float64))
        tensordict_reset.set(TRACE_VALID, torch.zeros(n, dtype=torch.bool))
        return tensordict_reset

    def transform_output_spec(self, output_spec):
        output_spec = super().transform_output_spec(output_spec)
        observation_spec = output_spec["full_observation_spec"]
        n = self._base().executor.substeps * self.action_horizon
        for key in TRACE_KEYS:
            observation_spec[key] = Unbounded(shape=(n, 3), dtype=torch.float64)
        observation_spec[TRACE_VALID] = Bounded(low=0, high=1, shape=(n,), dtype=torch.bool)
        output_spec["full_observation_spec"] = observation_spec
        return output_spec

    def transform_input_spec(self, input_spec):
        # MultiAction declares a dynamic chunk length; ours is fixed: (action_horizon, 28)
        action = input_spec["full_action_spec"]["action"].clone()
        input_spec["full_action_spec"]["action"] = action.unsqueeze(input_spec.ndim).expand(
            *input_spec.shape, self.action_horizon, *action.shape[input_spec.ndim:])
        return input_spec
