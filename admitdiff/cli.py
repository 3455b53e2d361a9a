"""The `admitdiff` command: argument parsing, then one call into a layer per subcommand.

A user's mistake (:class:`admitdiff.errors.UserError`, a bad argument) prints one line and exits with status 2;
``--debug`` shows the traceback. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from admitdiff import __version__
from admitdiff.keys import ALL_TASKS, TASKS
from admitdiff.errors import EXIT_USER_ERROR, UserError, one_line

DESCRIPTION = """\
admitdiff learns force-aware, compliant manipulation policies from demonstrations (the AdmitDiff Policy):
collect scripted or teleoperated demonstrations of five contact-rich tasks on a simulated UR5e arm with a
LEAP Hand, train diffusion policies that predict the pose, the fingers and the desired contact force, and
evaluate them with admittance control against Diffusion Policy and Consistency Policy.

Start with `admitdiff demo` (the whole study on one task) or `admitdiff demo --preset smoke` (one minute)."""

TASK_NAMES = TASKS   # the --task choices (ours)
ALL_TASK_NAMES = ALL_TASKS  # where robosuite's Door and Wipe work too (collect: Wipe; eval)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error: ``admitdiff <cmd>: error: <what> (see admitdiff <cmd> --help)``."""

    def error(self, message: str):
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Help(argparse.RawDescriptionHelpFormatter):
    """Help that shows every option's default (unless its text already says it, or there is none) and keeps
    the description's line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.required or action.default is None or action.default is False \
                or action.default == argparse.SUPPRESS:
            return text
        return text + " (default: %(default)s)"


def _names(choices: tuple[str, ...] | None = None):
    """argparse type: a comma-separated list of names (each one of ``choices`` when given)."""
    def parse(value: str) -> list[str]:
        names = [v.strip() for v in value.split(",") if v.strip()]
        bad = [n for n in names if choices is not None and n not in choices]
        if not names or bad:
            raise argparse.ArgumentTypeError(f"{value!r}: expected a comma-separated list"
                                             + (f" of {', '.join(choices)}" if choices else ""))
        return list(dict.fromkeys(names))
    return parse


def _count(minimum: int):
    """argparse type: an int >= ``minimum``, with a message that says so."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {v}")
        return v

    parse.__name__ = f"int>={minimum}"
    return parse


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {v}")
    return v


def _force_limit(text: str) -> float | str:
    """argparse type of ``--force-limit``: a force > 0 (N) or ``"off"``."""
    return "off" if text.strip().lower() == "off" else _positive_float(text)


def admittance_field(text: str) -> tuple[str, object]:
    """argparse type of ``--admittance``: ``FIELD=VALUE``, the value read as YAML (``stiffness=[3000,1000,1000]``,
    ``max_speed_m_s=0.2``, ``force_limit_n=null``); the field and the value are checked by ``AdmittanceConfig``."""
    import yaml

    field, sep, value = text.partition("=")
    if not sep or not field.strip():
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE (e.g. stiffness=[3000,1000,1000]), got {text!r}")
    try:
        return field.strip(), yaml.safe_load(value)
    except yaml.YAMLError:
        raise argparse.ArgumentTypeError(f"{field.strip()}: {value!r} is not a YAML value") from None


def _admittance_overrides(args: argparse.Namespace) -> dict | None:
    """``--admittance`` fields and ``--force-limit`` as one mapping of the task's admittance config to replace."""
    overrides = dict(args.admittance or ())
    if args.force_limit is not None:
        if "force_limit_n" in overrides:
            raise UserError("eval: --force-limit and --admittance force_limit_n=... both set the limit; give one")
        overrides["force_limit_n"] = None if args.force_limit == "off" else args.force_limit
    return overrides or None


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


def _eval_cells(args: argparse.Namespace) -> list[tuple[str, Path, str, Path | None]]:
    """The cells one `admitdiff eval` runs: (task, export folder, mode, results folder or None)."""
    from admitdiff.keys import task_slug

    tasks = args.task
    if args.method is None:
        if args.policy is None or len(tasks) > 1:
            raise UserError("eval: give --policy EXPORT for one --task, or --study ROOT --method M[,M...] for "
                            "several tasks and methods")
        return [(tasks[0], Path(args.policy), args.mode, Path(args.out) if args.out else None)]
    from admitdiff.presets import EVALS

    if args.policy is not None or args.study is None:
        raise UserError("eval: --method takes the exports from a study folder (--study ROOT, as `admitdiff demo` "
                        "and tools/reproduce.py write it), not --policy")
    bad = [m for m in args.method if m not in EVALS]
    if bad:
        raise UserError(f"eval --method: unknown {bad}; choices are {list(EVALS)}")
    out = Path(args.out) if args.out else Path("results")
    cells = [(t, Path(args.study) / "runs" / task_slug(t) / EVALS[m][0] / "export", EVALS[m][1],
              out / f"{task_slug(t)}_{m}") for t in tasks for m in args.method]
    missing = sorted({str(c[1]) for c in cells if not (c[1] / "config.json").is_file()})
    if missing:   # before any cell runs, not after the first ones
        raise UserError(f"eval --study {args.study}: no policy export at {', '.join(missing)} (train those runs "
                        "first, e.g. tools/reproduce.py --stages collect train)")
    return cells


def _cmd_eval(args: argparse.Namespace) -> int:
    import contextlib
    import json

    from admitdiff.evaluation.policy_module import ChunkOptions
    from admitdiff.evaluation.rollout import evaluate, policy_device
    from admitdiff.evaluation.tracking import log_evaluation
    from admitdiff.keys import task_slug

    overrides = _admittance_overrides(args)
    execution = ChunkOptions(execute_points=args.execute_points, blend_points=args.blend, ensemble=args.ensemble,
                             ensemble_taper=args.ensemble_taper, warm_start=args.warm_start,
                             samples_per_chunk=args.samples, finger_cutoff_hz=args.finger_cutoff,
                             pos_offset_m=args.pos_offset)
    cells = _eval_cells(args)
    policy_device(args.device, args.backend)   # a bad --device fails before a Ray cluster is started for it
    cluster = contextlib.nullcontext()
    if args.backend == "ray":
        from admitdiff.evaluation.ray_backend import ray_cluster

        cluster = ray_cluster(args.address, args.workers)   # one cluster for every cell of this call
    elif args.address is not None:
        raise UserError("eval: --address is for --backend ray")
    with cluster:
        for task, policy, mode, out in cells:
            summary = evaluate(task, policy, mode=mode, trials=args.trials, workers=args.workers, video=args.video,
                               out=out, seed=args.seed, max_seconds=args.seconds, backend=args.backend,
                               address=args.address, split=args.split, num_steps=args.num_steps,
                               dp_inference=args.dp_inference, execution=execution, device=args.device,
                               admittance_overrides=overrides)
            out = out or Path("results") / f"{task_slug(summary['task'])}_{summary['method']}"
            tracked = log_evaluation([out], backend=args.log, save_dir=out / "tracking", name=out.name)
            print(json.dumps(summary, indent=2))
            if tracked:
                print(f"logged to {args.log}: {tracked}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from admitdiff.evaluation.report import build_report, find_runs

    runs, problems = find_runs(args.runs)
    if not runs:
        why = "; ".join(problems) if problems else "no meta.json or episodes.csv in them"
        raise UserError(f"no evaluation results in {' '.join(map(str, args.runs))} ({why}); give the folders "
                        "`admitdiff eval` wrote (results/<task>_<method>) or a folder of them")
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


def _cmd_dataset(args: argparse.Namespace) -> int:
    from admitdiff.data import lerobot  # needs the extra admitdiff[lerobot]; says so when missing

    if args.action == "export":
        out = lerobot.export_lerobot(args.src, args.dst, repo_id=args.repo_id, include_failed=args.include_failed,
                                     overwrite=args.overwrite)
        print(f"LeRobot dataset written to {out}")
    else:
        store = lerobot.import_lerobot(args.src, args.dst, task=args.task, require_force=not args.no_force)
        print(f"{store.num_episodes} episodes imported into {args.dst}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    import dataclasses
    import json
    import time

    from admitdiff.pipeline import PRESETS, run_study

    preset = dataclasses.replace(PRESETS[args.preset], low_dim=args.obs == "lowdim")
    if args.trials:
        preset = dataclasses.replace(preset, trials=args.trials)
    if args.workers:
        preset = preset.with_workers(args.workers)
    if args.lanes:
        preset = dataclasses.replace(preset, lanes=args.lanes)
    out = args.out or f"runs/{args.preset}{'_lowdim' if preset.low_dim else ''}"
    t0 = time.perf_counter()
    print(f"admitdiff demo: preset {preset.name!r}, task {args.task}, observations {args.obs}, output {out}")
    res = run_study([args.task], preset, root=out, quiet=True)
    report = open(res["report"]).read()
    table = report.split("## Success rate", 1)[1].split("## Contact force per task", 1)[0]
    print("\n## Success rate" + table)
    print(json.dumps({"timings_s": res["timings"], "wall_s": round(time.perf_counter() - t0, 1)}, indent=2))
    print(f"report: {res['report']}")
    from admitdiff.evaluation.tracking import log_evaluation

    tracked = log_evaluation([res["results"]], backend=preset.logger, save_dir=Path(out) / "tracking",
                             name=f"{preset.name}_{args.task}")
    print(f"evaluation logged to {preset.logger}: {tracked}")
    return 0


def _sub(sub, name: str, help: str, **kw) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".", formatter_class=_Help, **kw)


def _add_sim_commands(sub) -> None:
    a = _sub(sub, "assets", "download (once) and extract the UR5e + LEAP Hand models into the user cache")
    a.add_argument("--force", action="store_true", help="re-download and re-extract")
    a.add_argument("--quiet", action="store_true", help="print nothing when the models are already there")
    a.set_defaults(func=_cmd_assets)

    c = _sub(sub, "check-sim", "build the UR5e + LEAP scene, step it, render both cameras, print rates and the F/T at rest")
    c.add_argument("--out", default="outputs/check-sim", help="folder for the PNGs and check_sim.json")
    c.add_argument("--seconds", type=_positive_float, default=2.0, help="sim time to step with random small targets (s)")
    c.add_argument("--image-size", type=_count(16), default=96, help="square image size (px)")
    c.add_argument("--smoke", action="store_true", help="a 0.2 s run for tests")
    c.set_defaults(func=_cmd_check_sim)

    co = _sub(sub, "collect", "scripted compliant demonstrations into the demonstration store (resumable)")
    co.add_argument("--task", required=True, choices=ALL_TASK_NAMES,
                    help="the task (robosuite:wipe: robosuite's own Wipe, low-dimensional)")
    co.add_argument("--episodes", type=_count(1), default=50, help="episodes the store should hold when done")
    co.add_argument("--image-size", type=_count(0), default=0,
                    help="render the task's cameras at this size (px); 0 = low-dimensional observations only")
    co.add_argument("--workers", type=_count(1), default=1, help="worker processes")
    co.add_argument("--seed", type=_count(0), default=0, help="world seed of the first episode (episode i uses seed + i)")
    co.add_argument("--out", default=None, help="store folder (default: data/<task>, ':' written as '_')")
    co.add_argument("--drop-failed", action="store_true",
                    help="do not store failed demonstrations (default: keep them, marked success=False)")
    co.set_defaults(func=_cmd_collect)

    tg = _sub(sub, "tune-gains", "fit per-axis admittance gains in sim (beyond the paper) and compare with the paper's")
    tg.add_argument("--task", required=True, choices=TASK_NAMES, help="the task")
    tg.add_argument("--episodes", type=_count(1), default=3, help="recorded demonstrator rollouts to identify and tune on")
    tg.add_argument("--steps", type=_count(1), default=150, help="gradient steps")
    tg.add_argument("--lr", type=_positive_float, default=0.05, help="learning rate of the gain fit")
    tg.add_argument("--out", default="results/tune-gains", help="output folder")
    tg.set_defaults(func=_cmd_tune_gains)


def _add_execution_options(ev) -> None:
    """``admitdiff eval``'s execution options (issue 23's ChunkOptions, the admittance overrides, DP's sampler);
    each off by default: the paper's execution."""
    ev.add_argument("--execute-points", type=_count(1), default=None,
                    help="execute only the first N points of every chunk (To <= N <= the export's Ta), then predict "
                         "the next (issue 23; default: the export's Ta, the paper's execution)")
    ev.add_argument("--blend", type=_count(0), default=0,
                    help="cross-fade the first N points of each chunk from the previous chunk's overlap (default 0)")
    ev.add_argument("--ensemble", type=float, default=None, metavar="M",
                    help="ACT's temporal ensembling: every executed point the mean of every kept chunk's prediction "
                         "for its step, the k-th oldest weighted exp(-M k) (ACT: 0.01); default off")
    ev.add_argument("--warm-start", type=float, default=None, metavar="SIGMA",
                    help="start each chunk's sampler from the previous chunk (shifted by the executed points) "
                         "noised to SIGMA (normalized action units; SDEdit) instead of pure noise (issue 23; "
                         "teacher and student exports; default off, the paper's sampling)")
    ev.add_argument("--ensemble-taper", action="store_true",
                    help="with --ensemble: fade each chunk in and out (a Hann window over its points) instead of "
                         "ACT's full-weight entry and exit at every hand-over (issue 23; default off)")
    ev.add_argument("--samples", type=_count(1), default=1, metavar="K",
                    help="sample K chunks per observation (one batched pass) and execute their mean: the sampler's "
                         "spread shrinks by sqrt(K) (issue 23; default 1, the paper)")
    ev.add_argument("--finger-cutoff", type=_positive_float, default=None, metavar="HZ",
                    help="low-pass the executed finger targets (first order, HZ cut-off at the 10 Hz policy rate) "
                         "across points and chunks (issue 23; default off, the fingers as predicted)")
    ev.add_argument("--pos-offset", type=float, nargs=3, default=None, metavar=("DX", "DY", "DZ"),
                    help="add a constant world-frame offset (m) to every executed p_d: a probe of where the policy "
                         "holds an object, or a calibration offset (issue 23; default off)")
    ev.add_argument("--force-limit", type=_force_limit, default=None, metavar="N|off",
                    help="the protective force limit (N) every controller backs off at, or 'off' (default: the "
                         "task's admittance.force_limit_n); meta.json records the admittance config that ran")
    ev.add_argument("--admittance", type=admittance_field, action="append", metavar="FIELD=VALUE",
                    help="replace a field of the task's admittance config in every env, the value as YAML (e.g. "
                         "stiffness=[3000,1000,1000] for per-axis N/m, damping=...); repeatable; meta.json "
                         "records the config that ran")
    ev.add_argument("--dp-inference", choices=["ancestral", "ddim"], default=None,
                    help="sample a DP (DDPM) export with DDPM's ancestral steps or deterministic DDIM (with "
                         "--num-steps, e.g. 16) instead of its export's setting")


def _add_eval_commands(sub) -> None:
    ev = _sub(sub, "eval", "evaluate an exported policy in sim through a TorchRL collector")
    ev.add_argument("--task", required=True, type=_names(ALL_TASK_NAMES), metavar="TASK[,TASK...]",
                    help=f"the task, or several with --method (choices: {', '.join(ALL_TASK_NAMES)}; robosuite:door, "
                         "robosuite:wipe: robosuite's own tasks, low-dimensional policies)")
    ev.add_argument("--policy", default=None, help="export folder (model.safetensors + config.json)")
    ev.add_argument("--study", default=None, help="with --method: a study folder (`admitdiff demo --out`, "
                    "tools/reproduce.py): the exports are <study>/runs/<task>/<run>/export")
    ev.add_argument("--method", type=_names(), default=None, metavar="M[,M...]",
                    help="evaluate these methods of --study on every --task (dp, cp, admitdiff_wo_fc, admitdiff), "
                         "one results folder each: <out>/<task>_<method>")
    ev.add_argument("--mode", choices=["admittance", "position"], default="admittance",
                    help="with --policy: position = the paper's 'w/o FC' ablation for an AdmitDiff policy")
    ev.add_argument("--trials", type=_count(1), default=20, help="evaluation episodes (per cell)")
    ev.add_argument("--workers", type=_count(1), default=1,
                    help="parallel envs: ParallelEnv processes (local) or Ray workers, one CPU each (ray)")
    ev.add_argument("--backend", choices=["local", "ray"], default="local",
                    help="local: a TorchRL collector over a ParallelEnv; ray: TorchRL's RayCollector on a Ray "
                         "cluster (the same episodes for the same seeds)")
    ev.add_argument("--device", default="cpu",
                    help="where the policy runs: cpu, cuda or auto (the GPU if there is one) (batched inference on the GPU; the physics stays on the "
                         "CPU workers)")
    ev.add_argument("--address", default=None,
                    help="with --backend ray: a running cluster ('auto' or HOST:PORT); default: start a local one")
    ev.add_argument("--video", action="store_true", help="write global-camera mp4s of the first episode per env")
    ev.add_argument("--seed", type=_count(0), default=0, help="evaluation seed (world seeds are drawn from it, >= 1e6)")
    ev.add_argument("--split", choices=["dev", "test"], default="dev",
                    help="the world seeds' set: dev (even seeds: anything you tune on) or test (odd seeds: final "
                         "tables only; never look at them while developing)")
    ev.add_argument("--seconds", type=_positive_float, default=None,
                    help="episode time limit (s; default: the task's episode_seconds)")
    ev.add_argument("--num-steps", type=_count(1), default=None,
                    help="sampler steps of a teacher / DDPM policy (default: its export's)")
    _add_execution_options(ev)
    ev.add_argument("--out", default=None, help="results folder (default: results/<task>_<method>, ':' as '_'); "
                    "with --method the folder of the cells' folders (default: results)")
    ev.add_argument("--log", choices=["wandb", "tensorboard", "csv", "none"], default="wandb",
                    help="tracking backend for the cell's success, forces, plots and a video, in <out>/tracking "
                         "(wandb offline unless WANDB_MODE=online)")
    ev.set_defaults(func=_cmd_eval)

    rp = _sub(sub, "report", "Markdown report (tables, plots, videos) over results folders")
    rp.add_argument("runs", nargs="+", help="results folders (one run each, or a folder of runs)")
    rp.add_argument("--out", default="results/report", help="report folder")
    rp.set_defaults(func=_cmd_report)

    tp = _sub(sub, "teleop", "teleoperate the simulated robot (keyboard, spacemouse, replay:<file>) and record")
    tp.add_argument("--task", required=True, choices=TASK_NAMES, help="the task")
    tp.add_argument("--device", default="keyboard", help="keyboard | spacemouse | replay:<file> | t265 | leap | t265+leap")
    tp.add_argument("--record", default=None, help="demonstration store folder to append the episode to (e.g. data/<task>)")
    tp.add_argument("--seed", type=_count(0), default=0, help="world seed of the episode")
    tp.add_argument("--seconds", type=_positive_float, default=None, help="episode time limit (default: the task's)")
    tp.add_argument("--haptics", default=None, help="serial port of the vibration-motor controller (pyserial URL)")
    tp.add_argument("--image-size", type=_count(0), default=0, help="also record camera images at this size (0: none)")
    tp.set_defaults(func=_cmd_teleop)


def _add_dataset_command(sub) -> None:
    ds = _sub(sub, "dataset", "convert demonstration stores to and from other formats (LeRobot v3 datasets)")
    act = ds.add_subparsers(dest="action", required=True, metavar="ACTION", parser_class=_Parser)
    ex = act.add_parser("export", help="an episode store -> a LeRobot dataset", formatter_class=_Help,
                        description="Write an episode store as a LeRobotDataset (v3 layout: parquet, mp4, meta/).")
    ex.add_argument("src", metavar="STORE", help="episode store folder (e.g. data/drawer)")
    ex.add_argument("dst", metavar="OUT", help="dataset folder to create")
    ex.add_argument("--repo-id", default=None, help="dataset repo id written into meta/ (default: admitdiff/<task>)")
    ex.add_argument("--include-failed", action="store_true", help="also export failed demonstrations")
    ex.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    im = act.add_parser("import", help="a LeRobot dataset -> an episode store", formatter_class=_Help,
                        description="Read a LeRobotDataset (admitdiff's or another's) into a new episode store.")
    im.add_argument("src", metavar="DIR", help="LeRobot dataset folder (holds meta/info.json)")
    im.add_argument("dst", metavar="STORE", help="episode store folder to create")
    im.add_argument("--task", default=None, choices=TASK_NAMES, help="the task (default: the dataset's own)")
    im.add_argument("--no-force", action="store_true",
                    help="accept a dataset without observation.wrench (zeros; only force-blind methods: DP, CP)")
    for p in (ex, im):
        p.add_argument("--format", choices=["lerobot"], default="lerobot", help="the other format")
    ds.set_defaults(func=_cmd_dataset)


def _add_demo_command(sub) -> None:
    from admitdiff.presets import PRESETS  # light: imports only admitdiff.keys at module level

    dm = _sub(sub, "demo", "the main job: collect drawer demos, train AdmitDiff + DP + CP, evaluate the 4 methods, report")
    dm.add_argument("--preset", choices=sorted(PRESETS), default="demo",
                    help="demo: ~22 min on 2 CPU cores from cameras; smoke: a few minutes (CI and the tests); study: 50 demos / 20 trials "
                         "(tools/reproduce.py); long: the study with 3x the teacher and DP steps; full: larger "
                         "networks, longer training")
    dm.add_argument("--task", default="drawer", choices=TASK_NAMES, help="the task")
    dm.add_argument("--obs", choices=["vision", "lowdim"], default="vision",
                    help="vision: the task's cameras + proprioception (+ the wrench for AdmitDiff), the paper's "
                         "setting; lowdim: the simulator's object state instead of images (cheaper, not available "
                         "on a real robot)")
    dm.add_argument("--trials", type=_count(1), default=None, help="evaluation episodes per method (default: the preset's)")
    dm.add_argument("--workers", type=_count(1), default=None, help="collection and evaluation processes (default: the preset's)")
    dm.add_argument("--lanes", type=_count(1), default=None,
                    help="stages side by side, each in its own process on its share of the cores (default: the "
                         "preset's: demo 2, the others 1)")
    dm.add_argument("--out", default=None, help="study folder (default: runs/<preset>, runs/<preset>_lowdim with "
                                                "--obs lowdim); reruns resume")
    dm.set_defaults(func=_cmd_demo)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="admitdiff", description=DESCRIPTION, formatter_class=_Help)
    p.add_argument("--version", action="version", version=f"admitdiff {__version__}")
    p.add_argument("--debug", action="store_true", help="show the traceback of a user error too")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name, what in LIGHTNING_COMMANDS.items():  # listed for --help; handled by LightningCLI in main()
        sub.add_parser(name, help=f"{what} (LightningCLI): admitdiff {name} -c conf/experiment/<task>_<method>.yaml "
                                  f"[--print_config] [overrides]; admitdiff {name} --help for its options", add_help=False)
    _add_demo_command(sub)
    _add_sim_commands(sub)
    _add_eval_commands(sub)
    _add_dataset_command(sub)
    return p


LIGHTNING_COMMANDS = {"fit": "train a policy", "validate": "the validation loss of a checkpoint",
                      "test": "the test loss of a checkpoint"}


def _run_lightning(argv: list[str]) -> int:
    """LightningCLI owns fit/validate/test (YAML configs in conf/, --print_config, overrides)."""
    from admitdiff.training.cli import cli_main

    cli_main(list(argv))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv[:1] or os.environ.get("ADMITDIFF_DEBUG") == "1"
    if argv[:1] == ["--debug"]:
        argv = argv[1:]
    command = argv[0] if argv else None
    try:
        if command in LIGHTNING_COMMANDS:
            return _run_lightning(argv)
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except UserError as e:
        if debug:
            raise
        print(f"admitdiff{' ' + command if command else ''}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("admitdiff: interrupted (a rerun resumes)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
