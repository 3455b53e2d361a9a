"""Training throughput (windows/s) of the three losses on synthetic windows, as JSON.

    python tools/bench_train.py [--batch-size 16] [--steps 5] [--threads 1] [--modes lowdim,vision]

One optimizer step = the policy's loss (EDM teacher L_DSM, CTM student L_cons with a frozen teacher and
target network, DDPM) + backward + AdamW, paper-size networks, no Lightning and no data loading (those
are measured by a real ``admitdiff fit``). Prints {"results": {mode: {method: {"windows_per_s",
"step_ms_p50"}}}}.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from admitdiff import keys
from admitdiff.models.normalizer import unit_stats
from admitdiff.models import AdmitDiffPolicy, PolicyConfig


def _batch(cfg: PolicyConfig, b: int, device: torch.device) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    out = {k: (torch.randint(0, 256, (b, cfg.obs_horizon, *s), generator=g, dtype=torch.uint8) if len(s) == 3
               else torch.rand(b, cfg.obs_horizon, *s, generator=g)) for k, s in cfg.obs_spec().items()}
    out[keys.ACTION] = torch.rand(b, cfg.pred_horizon, keys.ACTION_DIM, generator=g) * 2 - 1
    out[keys.PAD_MASK] = torch.ones(b, cfg.pred_horizon, dtype=torch.bool)
    return {k: v.to(device) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--modes", default="lowdim,vision")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    modes = {"lowdim": dict(cameras=(), object_state_dim=7), "vision": dict(cameras=("global", "palm"))}
    results: dict[str, dict] = {}
    for mode in args.modes.split(","):
        results[mode] = {}
        for name in ("teacher", "student", "dp"):
            kw = dict(method="dp") if name == "dp" else dict(method="admitdiff", sampler="teacher")
            cfg = PolicyConfig(**modes[mode], **kw)
            policy = AdmitDiffPolicy(cfg).to(device)
            policy.set_stats(unit_stats(cfg.normalized_dims()))
            if name == "student":
                teacher = policy.eval().requires_grad_(False)
                policy = AdmitDiffPolicy.student_from_teacher(teacher)
                target = AdmitDiffPolicy.student_from_teacher(teacher).eval().requires_grad_(False)

                def loss_fn(batch, p=policy, t=teacher, tg=target):
                    return p.distillation_loss(batch, t, tg)["loss"]
            else:
                def loss_fn(batch, p=policy):
                    return p.compute_loss(batch)["loss"]
            policy.train()
            opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
            batch = _batch(cfg, args.batch_size, device)
            times = []
            for i in range(args.steps + 1):
                t0 = time.perf_counter()
                loss = loss_fn(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if device.type == "cuda":
                    torch.cuda.synchronize()
                if i > 0:                      # the first step pays allocator / kernel warm-up
                    times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            results[mode][name] = {"windows_per_s": round(args.batch_size / med, 2), "step_ms_p50": round(med * 1e3, 1)}
    print(json.dumps({"device": str(device), "threads": args.threads, "batch_size": args.batch_size,
                      "steps": args.steps, "results": results}, indent=2))


if __name__ == "__main__":
    main()
