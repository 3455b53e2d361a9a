"""The policy as a TensorDict module: an observation window in, a whole chunk of Ta action points out.

It reads the observation stacks ``ChunkExecution`` writes ((..., Ta, ...) per key: every step of the last
chunk, or Ta copies of the reset observation), takes the last To steps as the window, predicts one chunk
for every env of the batch in ONE forward pass and writes the Ta points the policy's config executes.
"""

from __future__ import annotations

import time

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

LATENCY = "policy_latency_s"   # (1,) s, wall time of the forward pass that predicted this chunk (whole batch)


class ChunkPolicy(TensorDictModuleBase):
    """A chunk policy over an ``AdmitDiffPolicy`` for envs stepped through ``ChunkExecution``.

    Keyword Args:
        policy (AdmitDiffPolicy): the loaded export; its config sets To (``obs_horizon``), Ta
            (``action_horizon``) and the observation keys.
        seed (int): seeds the sampler's noise (one generator for the whole evaluation).
        num_steps (int, optional): sampler steps for the teacher / DDPM (default: the config's).

    Writes ``action`` (..., Ta, 28) float64, the executed points of the predicted chunk
    (``AdmitDiffPolicy.executed_points``: indices To - 1 .. To - 2 + Ta), and ``policy_latency_s`` (..., 1).

    .. note:: Stateless: the observation window comes from the env's own stacked output, so no per-env
        queue has to be reset. It needs Ta >= To (the window lies inside the last chunk).

    Examples:
        >>> module = ChunkPolicy(policy=load_policy("runs/drawer/admitdiff/export"))
        >>> td = env.reset()              # env = make_env("drawer", mode="admittance", action_horizon=8)
        >>> module(td)["action"].shape
        torch.Size([8, 28])
    """

    def __init__(self, *, policy, seed: int = 0, num_steps: int | None = None):
        super().__init__()
        c = policy.config
        if c.action_horizon < c.obs_horizon:
            raise ValueError(f"chunk execution needs action_horizon >= obs_horizon, got {c.action_horizon} < "
                             f"{c.obs_horizon}")
        self.policy = policy.eval()
        self.obs_horizon, self.action_horizon = int(c.obs_horizon), int(c.action_horizon)
        self.obs_keys = list(c.obs_spec())
        self.in_keys = list(self.obs_keys)
        self.out_keys = ["action", LATENCY]
        self.num_steps = num_steps
        self.generator = torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        batched = td.batch_dims > 0
        window = {}
        for key in self.obs_keys:
            x = td.get(key)                                      # (B, Ta, ...) or (Ta, ...)
            x = x if batched else x.unsqueeze(0)
            window[key] = x[:, -self.obs_horizon:].to(self.policy.device)   # (B, To, ...)
        t0 = time.perf_counter()
        chunk = self.policy.predict_chunk(window, self.generator, self.num_steps)   # (B, Tp, 28)
        latency = time.perf_counter() - t0
        action = self.policy.executed_points(chunk).to(torch.float64).cpu()          # (B, Ta, 28)
        lat = torch.full((action.shape[0], 1), latency, dtype=torch.float64)
        td.set("action", action if batched else action[0])
        td.set(LATENCY, lat if batched else lat[0])
        return td
