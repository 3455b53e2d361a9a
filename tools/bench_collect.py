"""Benchmark demonstration collection: demonstrations per minute per task, with and without images.

Prints JSON. Each cell collects ``--episodes`` fresh episodes into a temporary store with ``--workers``
processes (2 by default, the machine's cores), so the figure includes simulation, the scripted
demonstrator, rendering (when on: the task's cameras at 10 Hz, no shadows, collision geometry) and the atomic
store writes. Per cell: demonstrations/min, policy steps/s, camera frames/s; per task the images / low-dim wall
time ratio (issue 19: at most 3).

    python tools/bench_collect.py [--episodes 6] [--workers 2] [--tasks drawer door]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tasks", nargs="*", default=None)
    args = ap.parse_args()
    from admitdiff import keys
    from admitdiff.demos import DEMONSTRATORS
    from admitdiff.data import EpisodeStore
    from admitdiff.data.store import IMAGE_KEYS
    from admitdiff.demos.collect import CollectConfig, collect

    tasks = args.tasks or [t for t in keys.TASKS if t in DEMONSTRATORS]
    out = {"episodes": args.episodes, "workers": args.workers, "results": {}}
    for task in tasks:
        for images in (False, True):
            with tempfile.TemporaryDirectory() as d:
                cfg = CollectConfig(task=task, episodes=args.episodes, out=f"{d}/{task}", workers=args.workers,
                                    images=images)
                t0 = time.perf_counter()
                s = collect(cfg, progress=False)
                wall = time.perf_counter() - t0
                store = EpisodeStore.open(cfg.out)
                steps = store.num_steps
                cams = [k for k in store.schema if k in IMAGE_KEYS]
            out["results"][f"{task}/{'images' if images else 'low_dim'}"] = {
                "demos_per_min": round(60 * s["kept"] / wall, 2), "wall_s": round(wall, 1),
                "success_rate": round(s["successes"] / max(s["collected"], 1), 3),
                "policy_steps_per_s": round(steps / wall, 1), "cameras": len(cams),
                "frames_per_s": round(steps * len(cams) / wall, 1)}
        low, img = out["results"][f"{task}/low_dim"], out["results"][f"{task}/images"]
        out["results"][f"{task}/images_time_ratio"] = round(img["wall_s"] / low["wall_s"], 2)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
