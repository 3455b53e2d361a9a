"""Inference latency of the policy facade (``predict_chunk``: encoder + sampler), batch 1, CPU, as JSON.

    python tools/bench_inference.py [--repeats 20] [--threads 1] [--teacher-steps 100] [--down-dims 256,512,1024]
                                    [--encoder resnet18|cpu]

Paper-size networks by default (DP U-Net 256/512/1024, ResNet-18 per camera); ``--down-dims 64,128,256``
measures the ``full`` preset's CPU-sized U-Net. Random weights (latency does not depend on them). Two
observation modes: low-dim (proprioception + wrench + object state) and vision
(2 cameras, 96x96 uint8). Three samplers: the EDM teacher (Heun, ``--teacher-steps`` steps = 2N-1 network
evaluations), the CTM student (1 evaluation) and DP (DDPM, 100 evaluations).

Prints {"device", "threads", "results": {mode: {sampler: {"p50_ms", "p90_ms", "evaluations"}}},
"targets": {...}} where the targets (student < 10 ms low-dim, < 50 ms vision, student >= 30x faster than
the teacher; issue 19's >= 10x with the CPU encoder, ``--encoder cpu --down-dims 32,64,128`` = the demo preset's
networks) are evaluated from the measured numbers.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch

from admitdiff.models.normalizer import unit_stats
from admitdiff.models import AdmitDiffPolicy, DDPMConfig, EDMConfig, PolicyConfig, UNetConfig


def _obs(cfg: PolicyConfig) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {k: (torch.randint(0, 256, (1, cfg.obs_horizon, *s), generator=g, dtype=torch.uint8) if len(s) == 3
                else torch.rand(1, cfg.obs_horizon, *s, generator=g)) for k, s in cfg.obs_spec().items()}


def _time(policy: AdmitDiffPolicy, obs: dict, repeats: int, warmup: int = 2) -> list[float]:
    out = []
    cuda = policy.device.type == "cuda"
    with torch.inference_mode():
        for i in range(warmup + repeats):
            t0 = time.perf_counter()
            policy.predict_chunk(obs)
            if cuda:
                torch.cuda.synchronize()
            if i >= warmup:
                out.append((time.perf_counter() - t0) * 1e3)
    return out


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--teacher-repeats", type=int, default=3, help="the 100-step teacher is slow")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--teacher-steps", type=int, default=100)
    ap.add_argument("--modes", default="lowdim,vision")
    ap.add_argument("--device", default="cpu", help="cpu (the reported targets) or cuda")
    ap.add_argument("--down-dims", default="256,512,1024", help="U-Net channels per level (paper: 256,512,1024)")
    ap.add_argument("--encoder", choices=["resnet18", "cpu"], default="resnet18",
                    help="vision: the paper's ResNet-18 per camera, or the CPU presets' encoder "
                         "(admitdiff.presets.VISION_CPU_ENCODER)")
    args = ap.parse_args()
    from admitdiff.models import EncoderConfig
    from admitdiff.presets import VISION_CPU_ENCODER

    encoder = EncoderConfig(**(VISION_CPU_ENCODER if args.encoder == "cpu" else {}))
    down_dims = tuple(int(x) for x in args.down_dims.split(","))
    device = torch.device(args.device)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    modes = {"lowdim": dict(cameras=(), object_state_dim=7), "vision": dict(cameras=("global", "palm"))}
    results: dict[str, dict] = {}
    for mode in args.modes.split(","):
        results[mode] = {}
        for name, kw in (("teacher", dict(method="admitdiff", sampler="teacher")),
                         ("student", dict(method="admitdiff", sampler="student")),
                         ("dp", dict(method="dp"))):
            unet = UNetConfig(down_dims=down_dims, multi_level_fusion=name != "dp", multi_head=name != "dp")
            cfg = PolicyConfig(**modes[mode], **kw, edm=EDMConfig(num_steps=args.teacher_steps), ddpm=DDPMConfig(),
                               unet=unet, encoder=encoder)
            policy = AdmitDiffPolicy(cfg).eval()
            policy.set_stats(unit_stats(cfg.normalized_dims(), cfg.image_channels()))
            policy = policy.to(device)
            obs = {k: v.to(device) for k, v in _obs(cfg).items()}
            reps = args.teacher_repeats if name in ("teacher", "dp") else args.repeats
            ms = _time(policy, obs, reps, warmup=1 if name in ("teacher", "dp") else 3)
            results[mode][name] = {"p50_ms": round(statistics.median(ms), 3), "p90_ms": round(_pct(ms, 0.9), 3),
                                   "evaluations": policy.num_network_evaluations(), "repeats": reps}
    targets = {}
    if "lowdim" in results:
        targets["student_lowdim_p50_below_10ms"] = results["lowdim"]["student"]["p50_ms"] < 10.0
    if "vision" in results:
        targets["student_vision_p50_below_50ms"] = results["vision"]["student"]["p50_ms"] < 50.0
    for mode, r in results.items():
        speedup = r["teacher"]["p50_ms"] / r["student"]["p50_ms"]
        targets[f"{mode}_student_speedup_vs_teacher"] = round(speedup, 1)
        targets[f"{mode}_student_at_least_30x_faster"] = speedup >= 30.0
        targets[f"{mode}_student_at_least_10x_faster"] = speedup >= 10.0
    print(json.dumps({"device": str(device), "cpu": platform.processor() or platform.machine(), "threads": args.threads,
                      "unet_down_dims": list(down_dims), "encoder": args.encoder,
                      "encoder_config": {k: list(v) if isinstance(v, tuple) else v
                                         for k, v in vars(encoder).items()}, "torch": torch.__version__, "results": results, "targets": targets}, indent=2))


if __name__ == "__main__":
    main()
