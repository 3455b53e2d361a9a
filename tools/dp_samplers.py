"""One trained DP network under several samplers, offline: the sampled chunks' error on held-out windows, as JSON.

    python tools/dp_samplers.py --export <study>/runs/door/dp/export --store <study>/data/door
                                [--samplers ancestral:100 ddim:16 ddim:100] [--seeds 0 1] [--batch-size 128]
                                [--threads 1] [--out F.json]

The windows are the store's validation episodes (``WindowDataModule``'s split, the policy's own horizons and
keys): episodes the network did not train on. For each sampler (``inference:steps``) and noise seed it reports
``diagnostics.sampled_mse`` (the MSE of the sampled chunk against the demonstrated one, in the normaliser's
[-1, 1] units, padding left out) and the wall time. The closed-loop counterpart is ``admitdiff eval
--dp-inference ... --num-steps ...`` (docs/results.md, "DP's sampler").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch


def main() -> None:
    from admitdiff import keys
    from admitdiff.fileio import atomic_write_bytes
    from admitdiff.training.datamodule import WindowDataModule
    from admitdiff.training.diagnostics import sampled_mse
    from admitdiff.training.export import load_policy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--export", required=True, help="a DP policy export")
    ap.add_argument("--store", required=True, help="the demonstration store it was trained on")
    ap.add_argument("--samplers", nargs="+", default=["ancestral:100", "ddim:16", "ddim:100"],
                    help="inference:steps (ancestral = DDPM, ddim = deterministic DDIM)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    policy = load_policy(args.export)
    if policy.config.sampler != "ddpm":
        print(f"{args.export}: samples with {policy.config.sampler!r}, not DDPM", file=sys.stderr)
        sys.exit(2)
    dm = WindowDataModule(args.store, batch_size=args.batch_size, val_fraction=0.1)
    dm.use_policy(policy.config)
    dm.setup("fit")
    batch = next(iter(dm.val_dataloader()))
    rows = []
    for spec in args.samplers:
        inference, steps = spec.split(":")
        policy.config.ddpm = dataclasses.replace(policy.config.ddpm, inference=inference,
                                                 num_inference_steps=int(steps))
        t0 = time.perf_counter()
        mse = [sampled_mse(policy, batch, seed=s) for s in args.seeds]
        rows.append({"sampler": spec, "sampled_mse": [round(m, 5) for m in mse],
                     "mean": round(sum(mse) / len(mse), 5), "wall_s": round(time.perf_counter() - t0, 1)})
        print(json.dumps(rows[-1]), flush=True)
    out = {"export": args.export, "store": args.store, "windows": int(batch[keys.ACTION].shape[0]),
           "seeds": args.seeds, "rows": rows, "torch": torch.__version__}
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        atomic_write_bytes(Path(args.out), (text + "\n").encode())


if __name__ == "__main__":
    from admitdiff.errors import EXIT_USER_ERROR, UserError, one_line

    try:
        main()
    except UserError as e:   # a user's mistake (a missing export or store): one line, status 2
        print(f"dp_samplers: {one_line(e)}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR) from None
