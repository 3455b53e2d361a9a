"""The `admitdiff` command. This is the only module that wires the layers together."""

from __future__ import annotations

import argparse
import sys


def _cmd_assets(args: argparse.Namespace) -> int:
    from admitdiff.sim.assets import ensure_assets

    models = ensure_assets(quiet=args.quiet, force=args.force)
    if not args.quiet:
        print(f"UR5e:      {models.ur5e_xml}\nLEAP Hand: {models.leap_xml}")
    return 0


def _cmd_check_sim(args: argparse.Namespace) -> int:
    import json

    from admitdiff.sim.check import check_sim

    seconds = 0.2 if args.smoke else args.seconds
    report = check_sim(args.out, seconds=seconds, image_size=args.image_size, n_frames=3 if args.smoke else 20)
    print(json.dumps(report, indent=2))
    return 0 if not report["mujoco_warnings"] else 1


def _cmd_collect(args: argparse.Namespace) -> int:
    import json

    from admitdiff.demos.collect import CollectConfig, collect

    cfg = CollectConfig(task=args.task, episodes=args.episodes, out=args.out, seed=args.seed, workers=args.workers,
                        images=args.image_size > 0, image_size=args.image_size or 96, drop_failed=args.drop_failed)
    summary = collect(cfg)
    summary.pop("attempted_seeds", None)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_tune_gains(args: argparse.Namespace) -> int:
    import json

    from admitdiff.evaluation.gains import tune_task_gains

    rep = tune_task_gains(args.task, episodes=args.episodes, steps=args.steps, lr=args.lr, out_dir=args.out)
    sim = rep["sim_rmse_n"]
    print(json.dumps({k: rep[k] for k in ("task", "paper_gains", "tuned_gains", "model_rmse_n", "zeta_contact", "out")},
                     indent=2))
    print(f"force-tracking RMSE in sim on the same {len(rep['seeds'])} episodes: "
          f"paper gains {sim['paper']['rmse_n']:.3f} N, tuned gains {sim['tuned']['rmse_n']:.3f} N")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    import json

    from admitdiff.evaluation.rollout import evaluate

    summary = evaluate(args.task, args.policy, mode=args.mode, trials=args.trials, workers=args.workers,
                       video=args.video, out=args.out, seed=args.seed)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from admitdiff.evaluation.report import build_report

    path = build_report(args.runs, args.out)
    print(path.read_text())
    print(f"report written to {path}")
    return 0


def _cmd_teleop(args: argparse.Namespace) -> int:
    import json

    from admitdiff.teleop.run import run_teleop

    summary = run_teleop(args.task, args.device, record=args.record, seed=args.seed, max_seconds=args.seconds,
                         haptics_port=args.haptics, images=args.image_size > 0)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    import dataclasses
    import json
    import time

    from admitdiff.pipeline import PRESETS, run_study

    preset = PRESETS[args.preset]
    if args.trials:
        preset = dataclasses.replace(preset, trials=args.trials)
    if args.workers:
        preset = dataclasses.replace(preset, workers=args.workers)
    out = args.out or f"runs/{args.preset}"
    t0 = time.perf_counter()
    print(f"admitdiff demo: preset {preset.name!r}, task {args.task}, output {out}")
    res = run_study([args.task], preset, root=out)
    report = open(res["report"]).read()
    table = report.split("## Success rate", 1)[1].split("## Contact force per task", 1)[0]
    print("\n## Success rate" + table)
    print(json.dumps({"timings_s": res["timings"], "wall_s": round(time.perf_counter() - t0, 1)}, indent=2))
    print(f"report: {res['report']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from admitdiff.pipeline import PRESETS  # light: imports only admitdiff.keys at module level

    p = argparse.ArgumentParser(prog="admitdiff", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    for name in LIGHTNING_COMMANDS:  # listed for --help; handled by LightningCLI in main()
        sub.add_parser(name, help=f"LightningCLI {name}: admitdiff {name} -c conf/experiment/<task>_<method>.yaml "
                                  "[--print_config] [overrides]", add_help=False)
    a = sub.add_parser("assets", help="download (once) and extract the UR5e + LEAP Hand models into the user cache")
    a.add_argument("--force", action="store_true", help="re-download and re-extract")
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=_cmd_assets)

    c = sub.add_parser("check-sim", help="build the UR5e + LEAP scene, step it, render both cameras, print rates and the F/T at rest")
    c.add_argument("--out", default="outputs/check-sim", help="folder for the PNGs and check_sim.json")
    c.add_argument("--seconds", type=float, default=2.0, help="sim time to step with random small targets (s)")
    c.add_argument("--image-size", type=int, default=96, help="square image size (px)")
    c.add_argument("--smoke", action="store_true", help="a 0.2 s run for tests")
    c.set_defaults(func=_cmd_check_sim)

    co = sub.add_parser("collect", help="scripted compliant demonstrations into the demonstration store (resumable)")
    co.add_argument("--task", required=True, help="task name (insertion, door, drawer, wipe, draw)")
    co.add_argument("--episodes", type=int, default=50, help="episodes the store should hold when done")
    co.add_argument("--image-size", type=int, default=0,
                    help="render the task's cameras at this size (px); 0 = low-dimensional observations only")
    co.add_argument("--workers", type=int, default=1, help="worker processes")
    co.add_argument("--seed", type=int, default=0, help="world seed of the first episode (episode i uses seed + i)")
    co.add_argument("--out", default=None, help="store folder (default data/<task>)")
    co.add_argument("--drop-failed", action="store_true",
                    help="do not store failed demonstrations (default: keep them, marked success=False)")
    co.set_defaults(func=_cmd_collect)

    tg = sub.add_parser("tune-gains", help="fit per-axis admittance gains in sim (beyond the paper) and compare with the paper's")
    tg.add_argument("--task", required=True)
    tg.add_argument("--episodes", type=int, default=3, help="recorded demonstrator rollouts to identify and tune on")
    tg.add_argument("--steps", type=int, default=150, help="gradient steps")
    tg.add_argument("--lr", type=float, default=0.05)
    tg.add_argument("--out", default="results/tune-gains")
    tg.set_defaults(func=_cmd_tune_gains)

    ev = sub.add_parser("eval", help="evaluate an exported policy in sim through a TorchRL collector")
    ev.add_argument("--task", required=True)
    ev.add_argument("--policy", required=True, help="export folder (model.safetensors + config.json)")
    ev.add_argument("--mode", choices=["admittance", "position"], default="admittance",
                    help="position = the paper's 'w/o FC' ablation for an AdmitDiff policy")
    ev.add_argument("--trials", type=int, default=20)
    ev.add_argument("--workers", type=int, default=1, help="parallel envs (ParallelEnv)")
    ev.add_argument("--video", action="store_true", help="write global-camera mp4s of the first episode per env")
    ev.add_argument("--seed", type=int, default=0, help="evaluation seed (world seeds are drawn from it, >= 1e6)")
    ev.add_argument("--out", default=None, help="results folder (default results/<task>_<method>)")
    ev.set_defaults(func=_cmd_eval)

    rp = sub.add_parser("report", help="Markdown report (tables, plots, videos) over results folders")
    rp.add_argument("runs", nargs="+", help="results folders (one run each, or a folder of runs)")
    rp.add_argument("--out", default="results/report")
    rp.set_defaults(func=_cmd_report)

    tp = sub.add_parser("teleop", help="teleoperate the simulated robot (keyboard, spacemouse, replay:<file>) and record")
    tp.add_argument("--task", required=True)
    tp.add_argument("--device", default="keyboard", help="keyboard | spacemouse | replay:<file> | t265 | leap | t265+leap")
    tp.add_argument("--record", default=None, help="demonstration store folder to append the episode to (e.g. data/<task>)")
    tp.add_argument("--seed", type=int, default=0, help="world seed of the episode")
    tp.add_argument("--seconds", type=float, default=None, help="episode time limit (default: the task's)")
    tp.add_argument("--haptics", default=None, help="serial port of the vibration-motor controller (pyserial URL)")
    tp.add_argument("--image-size", type=int, default=0, help="also record camera images at this size (0: none)")
    tp.set_defaults(func=_cmd_teleop)

    dm = sub.add_parser("demo", help="the main job: collect drawer demos, train AdmitDiff + DP + CP, evaluate the 4 methods, report")
    dm.add_argument("--preset", choices=sorted(PRESETS), default="demo",
                    help="demo: ~16 min on 2 CPU cores; smoke: a minute (tests); study: 50 demos / 20 trials "
                         "(tools/reproduce.py); long: the study with 3x the teacher and DP steps; full: larger "
                         "networks, longer training")
    dm.add_argument("--task", default="drawer")
    dm.add_argument("--trials", type=int, default=None, help="evaluation episodes per method (preset default)")
    dm.add_argument("--workers", type=int, default=None)
    dm.add_argument("--out", default=None, help="study folder (default runs/<preset>); reruns resume")
    dm.set_defaults(func=_cmd_demo)
    return p


LIGHTNING_COMMANDS = ("fit", "validate", "test")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in LIGHTNING_COMMANDS:
        # LightningCLI owns these (YAML configs in conf/, --print_config, overrides): hand it the arguments
        from admitdiff.training.cli import cli_main

        cli_main(list(argv))
        return 0
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
