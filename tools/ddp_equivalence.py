"""DDP against one process: how far 2 CPU ranks of batch 8 land from one process of batch 16. Prints JSON.

    python tools/ddp_equivalence.py [--steps 6] [--lr 1e-3]

Runs ``tests/ddp_fit.py`` (the tiny teacher on a synthetic store, gloo) four times: 1 x 16 and 2 x 8, in float32 and
float64, and compares the EMA weights each fit exports (rank 0's ``export/model.safetensors``): the number of elements, how many
differ by more than 1e-6, and the largest difference. ``tests/test_ddp.py`` bounds the float32 figures; this prints
them (docs/distributed.md quotes its output).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
FIT = REPO / "tests" / "ddp_fit.py"


def _fit(store: Path, out: Path, devices: int, batch: int, precision: str, steps: int, lr: float) -> dict:
    env = dict(os.environ, WANDB_MODE="offline", WANDB_SILENT="true",
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, str(FIT), "--store", str(store), "--out", str(out), "--devices", str(devices),
                    "--batch", str(batch), "--steps", str(steps), "--lr", str(lr), "--precision", precision],
                   cwd=out.parent, env=env, check=True, capture_output=True, timeout=600)
    from safetensors.torch import load_file

    return {k: v for k, v in load_file(out / "export" / "model.safetensors").items() if v.is_floating_point()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--lr", type=float, default=1e-3)
    args = ap.parse_args()
    from admitdiff.data.synthetic import make_store

    out = {"steps": args.steps, "lr": args.lr, "single": "1 process x batch 16", "ddp": "2 gloo ranks x batch 8"}
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        make_store(root / "drawer", n_episodes=4, n_steps=24)   # the store tests/test_ddp.py trains on
        for precision in ("32-true", "64-true"):
            a = _fit(root / "drawer", root / f"one_{precision}", 1, 16, precision, args.steps, args.lr)
            b = _fit(root / "drawer", root / f"two_{precision}", 2, 8, precision, args.steps, args.lr)
            diff = torch.cat([(a[k].double() - b[k].double()).abs().flatten() for k in a])
            out[precision] = {"elements": diff.numel(), "beyond_1e-6": int((diff > 1e-6).sum()),
                              "max_abs_diff": float(diff.max())}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
