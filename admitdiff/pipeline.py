"""The end-to-end study: collect -> train (AdmitDiff teacher + student, DP, CP teacher + student) -> evaluate the
paper's four methods -> report. ``admitdiff demo`` runs it for one task on a small CPU budget;
``tools/reproduce.py`` runs it for all five tasks. Every stage is resumable: it is skipped when its output
(a store with enough episodes, an export, a results folder with all its trials) is already there, and a
killed training continues from its last checkpoint (``<run_dir>/checkpoints/last.ckpt``).

Training goes through the same LightningCLI entry as ``admitdiff fit`` with the per-task experiment YAML of
``conf/experiment/`` plus the overrides of a ``Preset`` (low-dimensional observations, model size, step
budget), so a demo run is an ordinary, inspectable training run: ``runs/<study>/<task>/<method>/``.

Methods (the paper's Table II rows):
    dp               Diffusion Policy: trained as DDPM (100 steps), sampled so (Preset.dp_inference, dp_num_steps),
                     no force in observation or action
    cp               Consistency Policy: EDM teacher -> CTM one-step student, no force
    admitdiff_wo_fc  the AdmitDiff student executed in ``position`` mode (paper's "w/o FC" ablation)
    admitdiff        the AdmitDiff student executed with admittance control
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

from admitdiff import keys
from admitdiff.errors import UserError
from admitdiff.presets import (CURVE_TEACHERS, EVALS, PRESETS, TRAININGS, VISION_CPU_ENCODER,  # noqa: F401
                               Preset)  # (re-exported: the study's names, one place)
from admitdiff.progress import Stage, StudyProgress, hms, quiet_third_party, stage_weight


def train_overrides(task: str, run: str, preset: Preset, store: Path, run_dir: Path, runs_root: Path,
                    teacher_path: Path | None = None) -> list[str]:
    """LightningCLI arguments for one training run of a study (on top of conf/experiment/<task>_<run>.yaml);
    ``teacher_path``: a student's teacher other than its teacher run's export (a kept checkpoint: the curve)."""
    from admitdiff.envs import object_state_dim
    from admitdiff.sim.tasks.base import CONF_DIR

    suffix, teacher = TRAININGS[run]   # the data's obs keys and horizons are the policy's (WindowDataModule)
    obs_dim = object_state_dim(task)
    experiment = CONF_DIR.parent / "experiment" / f"{keys.task_slug(task)}_{suffix}.yaml"
    args = ["fit", "-c", str(experiment), "--run_dir", str(run_dir),
            "--data.data_root", str(store), "--data.batch_size", str(preset.batch_size),
            "--trainer.max_steps", str(preset.steps[run]), "--trainer.max_epochs", "-1",
            "--trainer.check_val_every_n_epoch", "1000000", "--trainer.limit_val_batches", "2",
            "--model.init_args.optim.warmup_steps", str(preset.warmup_steps),
            "--model.init_args.optim.lr", str(preset.lr), "--seed_everything", str(preset.train_seed)]
    if teacher is None:  # the student inherits the architecture from its teacher
        p = "--model.init_args.policy."
        args += [p + "object_state_dim", str(obs_dim if preset.low_dim else 0),
                 p + "unet.down_dims", json.dumps(list(preset.unet_down_dims)),
                 p + "encoder.lowdim_hidden_dim", str(preset.lowdim_hidden_dim),
                 p + "encoder.lowdim_feature_dim", str(preset.lowdim_feature_dim)]
        if preset.low_dim:
            args += [p + "cameras", "[]"]
        else:
            for name, value in preset.vision_encoder.items():
                args += [p + "encoder." + name, json.dumps(list(value) if isinstance(value, tuple) else value)]
        if preset.keep_teacher_every and run in CURVE_TEACHERS:
            args += keep_checkpoints_args(preset.keep_teacher_every)
    else:
        args += ["--model.init_args.teacher_path", str(teacher_path or runs_root / teacher / "export"),
                 "--model.init_args.ctm.sample_sigmas", json.dumps(list(preset.student_sample_sigmas))]
    if preset.logger == "csv":  # ours appends to a resumed run's metrics.csv (Lightning's deletes it)
        args += ["--trainer.logger", "admitdiff.training.loggers.CSVLogger", "--trainer.logger.save_dir", str(run_dir)]
    elif preset.logger == "tensorboard":
        args += ["--trainer.logger", "lightning.pytorch.loggers.TensorBoardLogger",
                 "--trainer.logger.save_dir", str(run_dir)]
    return args


def keep_checkpoints_args(every: int) -> list[str]:
    """LightningCLI arguments that add a ModelCheckpoint keeping every ``every``-th step's checkpoint as
    ``<run_dir>/checkpoints/step=N.ckpt`` (all kept; the resume point ``last.ckpt`` is another callback's)."""
    return ["--trainer.callbacks+=lightning.pytorch.callbacks.ModelCheckpoint",
            "--trainer.callbacks.every_n_train_steps", str(every),
            "--trainer.callbacks.save_top_k", "-1", "--trainer.callbacks.filename", "{step}"]


def _has_export(run_dir: Path) -> bool:
    """A training run is finished once its policy export is complete (its manifest lands last)."""
    from admitdiff.training.export import is_exported

    return is_exported(run_dir / "export")


def _resume_args(run_dir: Path) -> list[str]:
    """``--ckpt_path last`` when a killed training left ``<run_dir>/checkpoints/last.ckpt``: the stage continues
    from that step (and in the same tracking run) instead of training again from step 0."""
    from admitdiff.training.resume import last_checkpoint

    return ["--ckpt_path", "last"] if last_checkpoint(run_dir) is not None else []


def _results_complete(path: Path, trials: int, split: str = "dev", execution: tuple | None = None) -> bool:
    """A results folder with at least ``trials`` episodes of the evaluation split ``split`` (results written
    before splits existed count as ``dev``), run with ``execution`` (``Preset.execution_for``'s pair; None:
    not checked)."""
    return cell_mismatch(path, trials, split, execution) is None


def _numbers(x):
    """``x`` as JSON would carry it, every int a float (meta.json's 3000 and the preset's 3000.0 are one value)."""
    if isinstance(x, dict):
        return {k: _numbers(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_numbers(v) for v in x]
    return float(x) if isinstance(x, int) and not isinstance(x, bool) else x


def cell_mismatch(path: Path, trials: int, split: str, execution: tuple | None = None) -> str | None:
    """Why the results folder ``path`` is not the cell a study wants (None: it is): no results, fewer than
    ``trials`` episodes, another split, or (``execution``: ``Preset.execution_for``'s (ChunkOptions, admittance
    overrides)) chunks executed otherwise than meta.json's ``execution`` and ``admittance_overrides`` record."""
    s, m = path / "summary.json", path / "meta.json"
    if not s.is_file():
        return "no results"
    have = json.loads(s.read_text()).get("trials", 0)
    if have < trials:
        return f"{have} of {trials} trials"
    meta = json.loads(m.read_text()) if m.is_file() else {}
    if meta.get("split", "dev") != split:
        return f"the {meta.get('split', 'dev')} split, not {split}"
    if execution is None:
        return None
    options, admittance = execution
    ran = dict(meta.get("execution", {}))
    ta = ran.pop("export_action_horizon", None)
    want = {"execute_points": options.execute_points or ta, **options.module_kwargs()}
    if _numbers(ran) != _numbers(want):
        return f"execution {ran}, not the preset's {want}"
    if _numbers(meta.get("admittance_overrides", {})) != _numbers(admittance):
        return f"admittance overrides {meta.get('admittance_overrides', {})}, not the preset's {admittance}"
    return None


STAGES = ("collect", "train", "eval", "curve")


def runs_for(methods: tuple[str, ...]) -> tuple[str, ...]:
    """The training runs the evaluation ``methods`` need (their exports and the teachers those distill from),
    in TRAININGS order; a ValueError names an unknown method."""
    bad = sorted(set(methods) - set(EVALS))
    if bad or not methods:
        raise UserError(f"methods must be a non-empty subset of {list(EVALS)}, got {list(methods)}")
    need = set()
    for m in methods:
        run = EVALS[m][0]
        while run is not None:
            need.add(run)
            run = TRAININGS[run][1]
    return tuple(r for r in TRAININGS if r in need)


def _check_vision_store(task: str, store, preset: Preset) -> None:
    """A vision study cannot train on a store collected without images."""
    if store is None or preset.low_dim:
        return
    if keys.is_robosuite(task):
        raise UserError(f"{task}: robosuite tasks are low-dimensional here; use a low-dimensional preset")
    from admitdiff.sim.tasks.base import TaskConfig

    need = [keys.CAMERA_KEYS[c] for c in TaskConfig.load(task).cameras]
    lacking = [k for k in need if k not in (store.schema or {})]
    if lacking:
        raise UserError(f"{store.root}: this demonstration store has no {lacking} images (collected for "
                        "low-dimensional training: `--obs lowdim` uses it); give the vision study its own folder")


def _pending(tasks: list[str], preset: Preset, root: Path, results: Path, stages: tuple[str, ...],
             methods: tuple[str, ...] = tuple(EVALS), split: str = "dev") -> list[tuple]:
    """The stages still to run, in order, as (progress Stage, kind, task, name); done ones are skipped (resume)."""
    from admitdiff.data import EpisodeStore
    from admitdiff.data.stats import stats_problem

    todo = []
    for task in tasks:
        if task not in keys.ALL_TASKS:
            raise UserError(f"unknown task {task!r}; choices are {list(keys.ALL_TASKS)}")
        slug = keys.task_slug(task)
        store_dir = root / "data" / slug
        existing = EpisodeStore.open(store_dir) if EpisodeStore.exists(store_dir) else None
        _check_vision_store(task, existing, preset)
        have = existing.num_episodes if existing else 0
        if "collect" in stages and (have < preset.episodes or stats_problem(existing) is not None):
            w = stage_weight("collect", n=max(1, preset.episodes - have), workers=preset.workers)
            todo.append((Stage(f"[{task}] collecting {preset.episodes} demonstrations", w), "collect", task, ""))
        for run in runs_for(methods) if "train" in stages else ():
            if not _has_export(root / "runs" / slug / run):
                w = stage_weight("train", n=preset.steps[run], method=run)
                todo.append((Stage(f"[{task}] training {run} ({preset.steps[run]} steps)", w), "train", task, run))
        trials = preset.trials_for(split)
        for method, (_, mode) in ((m, EVALS[m]) for m in EVALS if m in methods) if "eval" in stages else ():
            if not _results_complete(results / f"{slug}_{method}", trials, split, preset.execution_for(task, method)):
                w = stage_weight("eval", n=trials, workers=preset.workers, method=method)
                todo.append((Stage(f"[{task}] evaluating {method} ({trials} trials, {split} split, {mode} mode)", w),
                             "eval", task, method))
        if "curve" in stages:
            todo += _curve_pending(task, preset, root, curve_dir(results), methods, split)
    return todo


# ---- the budget curve (issue 18 item 6): success against teacher steps, for AdmitDiff and CP ----------------
# method -> (its teacher run, its student run); each kept teacher checkpoint gets its own student and cell
CURVE_METHODS = {"admitdiff": ("admitdiff_teacher", "admitdiff_student"), "cp": ("cp_teacher", "cp_student")}


def curve_dir(results: Path) -> Path:
    """Where a study's budget-curve cells go: beside its results folder (``results_test`` -> ``results_test_curve``),
    never inside it (the curve's cells are the same methods; the tables would take them for the final ones)."""
    return results.with_name(results.name + "_curve")


def curve_steps(preset: Preset, method: str) -> list[int]:
    """The teacher steps of ``method``'s curve below its final budget: every ``keep_teacher_every`` steps."""
    every, final = preset.keep_teacher_every, preset.steps[CURVE_METHODS[method][0]]
    return list(range(every, final, every)) if every else []


def curve_cell(task: str, method: str, steps: int) -> str:
    """A curve cell's folder name (the final point is the main cell, copied: :func:`copy_final_points`)."""
    return f"{keys.task_slug(task)}_{method}_teacher{steps}"


def _curve_pending(task: str, preset: Preset, root: Path, curve: Path, methods, split: str) -> list[tuple]:
    """The curve's student trainings and evaluations still to run (names ``<method>@<teacher steps>``)."""
    todo, runs_root, trials = [], root / "runs" / keys.task_slug(task), preset.trials_for(split)
    for method in (m for m in CURVE_METHODS if m in methods):
        student = CURVE_METHODS[method][1]
        for n in curve_steps(preset, method):
            if not _has_export(runs_root / f"{student}_teacher{n}"):
                w = stage_weight("train", n=preset.steps[student], method=student)
                todo.append((Stage(f"[{task}] curve: {student} from the teacher at {n} steps", w), "curve_train",
                             task, f"{method}@{n}"))
            if not _results_complete(curve / curve_cell(task, method, n), trials, split,
                                     preset.execution_for(task, method)):
                w = stage_weight("eval", n=trials, workers=preset.workers, method=method)
                todo.append((Stage(f"[{task}] curve: evaluating {method} at {n} teacher steps", w), "curve_eval",
                             task, f"{method}@{n}"))
    return todo


def _run_curve_stage(kind: str, task: str, name: str, preset: Preset, root: Path, curve: Path, log, quiet: bool,
                     backend: str, address: str | None, split: str) -> bool:
    """One curve stage: distil a student from the kept teacher checkpoint, or evaluate it like the final cell."""
    method, n = name.split("@")[0], int(name.split("@")[1])
    teacher, student = CURVE_METHODS[method]
    store, runs_root = root / "data" / keys.task_slug(task), root / "runs" / keys.task_slug(task)
    run_dir = runs_root / f"{student}_teacher{n}"
    if kind == "curve_train":
        from admitdiff.training.cli import cli_main

        ckpt = runs_root / teacher / "checkpoints" / f"step={n}.ckpt"
        if not ckpt.is_file():
            log(f"[{task}] curve: no {ckpt} (the teacher kept no checkpoint at {n} steps), {name} skipped")
            return False
        quiet_args = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"] \
            if quiet else []
        cli_main(train_overrides(task, student, preset, store, run_dir, runs_root, teacher_path=ckpt) + quiet_args
                 + _resume_args(run_dir))
        return True
    if not _has_export(run_dir):
        log(f"[{task}] curve: {run_dir} has no export, {name} not evaluated")
        return False
    _evaluate_cell(task, method, run_dir / "export", preset, curve / curve_cell(task, method, n), quiet, backend,
                   address, split, log)
    return True


def copy_final_points(tasks: list[str], preset: Preset, results: Path, curve: Path, methods) -> list[Path]:
    """The curve's last point is the final cell (the same export on the same seeds: an evaluation would repeat it
    exactly): its episodes.csv and meta.json copied into the curve folder, once it is complete and the curve
    has a point of its own (a teacher that kept no checkpoints has no curve)."""
    from admitdiff.evaluation.published import publish_cell

    done = []
    for task in tasks:
        for method in (m for m in CURVE_METHODS if m in methods and curve_steps(preset, m)):
            cell = results / f"{keys.task_slug(task)}_{method}"
            own = any((curve / curve_cell(task, method, n) / "episodes.csv").is_file()
                      for n in curve_steps(preset, method))
            if own and (cell / "episodes.csv").is_file():
                final = preset.steps[CURVE_METHODS[method][0]]
                done.append(publish_cell(cell, curve / curve_cell(task, method, final)))
    return done


def run_stage(kind: str, task: str, name: str, preset: Preset, root: Path, results: Path, log, quiet: bool,
               backend: str = "local", address: str | None = None, split: str = "dev") -> bool:
    """Run one pending stage; False if it could not run (an evaluation whose training has no export)."""
    store, runs_root = root / "data" / keys.task_slug(task), root / "runs" / keys.task_slug(task)
    if kind == "collect":
        from admitdiff.demos.collect import CollectConfig, collect

        s = collect(CollectConfig(task=task, episodes=preset.episodes, out=str(store), workers=preset.workers,
                                  images=not preset.low_dim), progress=not quiet)
        log(f"[{task}] demonstrations: {s['successes']}/{s['collected']} succeeded in {s.get('wall_s', 0)} s")
    elif kind == "train":
        from admitdiff.training.cli import cli_main

        run_dir = runs_root / name
        resume_args = _resume_args(run_dir)
        if resume_args:
            log(f"[{task}] {name}: resuming from {run_dir / 'checkpoints' / 'last.ckpt'}")
        quiet_args = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"] \
            if quiet else []
        cli_main(train_overrides(task, name, preset, store, run_dir, runs_root) + quiet_args + resume_args)
    elif kind.startswith("curve"):
        return _run_curve_stage(kind, task, name, preset, root, curve_dir(results), log, quiet, backend, address,
                                split)
    else:
        run = EVALS[name][0]
        out = results / f"{keys.task_slug(task)}_{name}"
        if _results_complete(out, preset.trials_for(split), split, preset.execution_for(task, name)):  # since planned
            log(f"[{task}] {name}: {out} is complete already, not evaluated again")
            return True
        if not _has_export(runs_root / run):  # only without the train stage
            log(f"[{task}] not evaluating {name}: {runs_root / run} has no export (train it first)")
            return False
        _evaluate_cell(task, name, runs_root / run / "export", preset, out, quiet, backend, address, split, log)
    return True


def _evaluate_cell(task: str, method: str, export: Path, preset: Preset, out: Path, quiet: bool, backend: str,
                   address: str | None, split: str, log=print) -> None:
    """Evaluate one cell the study's way: the preset's trials and execution (``Preset.execution_for``), DP's
    sampler. A finished cell already in ``out`` is left as it is if it is that (finished since the stages were
    planned), else moved aside first (:func:`set_aside`), never overwritten."""
    from admitdiff.evaluation.rollout import evaluate

    options = dict(dp_inference=preset.dp_inference, num_steps=preset.dp_num_steps) if method == "dp" else {}
    execution, admittance = preset.execution_for(task, method)
    if (out / "summary.json").is_file():
        why = cell_mismatch(out, preset.trials_for(split), split, (execution, admittance))
        if why is None:
            log(f"[{task}] {method}: {out} is complete already, not evaluated again")
            return
        log(f"[{task}] {method}: {out} holds {why}; moved to {set_aside(out)}, evaluating the preset's cell")
    options.update(execution=execution, admittance_overrides=admittance)
    # DP's own count batches its forward passes over local envs (a Ray worker runs its own policy copy)
    dp_own = method == "dp" and backend == "local" and preset.dp_workers
    workers = preset.dp_workers if dp_own else preset.workers
    evaluate(task, export, mode=EVALS[method][1], workers=workers, device="auto",
             trials=preset.trials_for(split), out=out, video=not keys.is_robosuite(task),
             progress=not quiet, backend=backend, address=address, split=split, **options)


def set_aside(cell: Path) -> Path:
    """Move the results folder ``cell`` to ``<its parent>_earlier/<name>`` (``-2``, ``-3``, ... if taken; beside the
    results folder, never in it: the tables read every cell there) and return where it went."""
    dest_dir = cell.parent.with_name(cell.parent.name + "_earlier")
    dest_dir.mkdir(parents=True, exist_ok=True)
    dest, k = dest_dir / cell.name, 2
    while dest.exists():
        dest, k = dest_dir / f"{cell.name}-{k}", k + 1
    cell.rename(dest)
    return dest


def run_stage_in_lane(kind: str, task: str, name: str, preset: Preset, root: Path, results: Path, quiet: bool,
                      backend: str, address: str | None, split: str) -> bool:
    """:func:`run_stage` in a stage's own process (``admitdiff.schedule``): its own bars off (several stages
    share the terminal), its messages printed; ``quiet`` silences the third-party messages as the parent did."""
    if quiet:
        quiet_third_party()
    return run_stage(kind, task, name, preset, root, results, print, True, backend, address, split)


def lanes_for(plan: list, lanes: int, backend: str) -> int:
    """How many stages of ``plan`` run side by side: ``lanes``, except one at a time for the budget curve's
    stages and for the Ray backend (its cluster connection belongs to this process)."""
    if backend == "ray" or any(kind.startswith("curve") for _, kind, _, _ in plan):
        return 1
    return max(1, min(lanes, len(plan)))


def _run_plan(plan: list, preset: Preset, root: Path, results: Path, log, quiet: bool, backend: str,
              address: str | None, split: str, lanes: int = 1) -> tuple[dict[str, float], dict[str, float]]:
    """Run the pending stages of :func:`run_study` under one progress line, ``lanes`` at a time
    (:func:`lanes_for`); returns this run's stage wall times (s) and every run's, which ``<root>/timings.json``
    keeps (a resumed run keeps what the earlier ones measured). Side by side, a stage's wall time is its own,
    overlapping the others'."""
    from admitdiff.fileio import atomic_write_bytes

    timings: dict[str, float] = {}
    timings_path = root / "timings.json"
    all_timings: dict[str, float] = json.loads(timings_path.read_text()) if timings_path.is_file() else {}
    progress = StudyProgress([p[0] for p in plan], desc=f"study {preset.name}", log=log)

    def record(entry: tuple, ran: bool, wall_s: float) -> None:
        _, kind, task, name = entry
        if ran:
            key = f"{task}/{kind}" + (f"/{name}" if name else "")
            timings[key] = all_timings[key] = round(wall_s, 1)
            atomic_write_bytes(timings_path, json.dumps(all_timings, indent=1).encode())

    cluster = contextlib.nullcontext()
    if backend == "ray" and any(p[1] == "eval" for p in plan):
        from admitdiff.evaluation.ray_backend import ray_cluster

        cluster = ray_cluster(address, preset.workers)
    lanes = lanes_for(plan, lanes, backend)
    try:
        with cluster:
            if lanes > 1:
                from admitdiff import schedule

                schedule.run_side_by_side(
                    plan, lanes, run_stage_in_lane,
                    lambda e: (e[1], e[2], e[3], preset, root, results, quiet, backend, address, split),
                    on_start=lambda i: progress.begin(plan[i][0]),
                    on_end=lambda i, ran, wall: (record(plan[i], ran, wall), progress.end(plan[i][0]),
                                                 progress.log(f"{plan[i][0].label}: done in {hms(wall)}")))
            else:
                for entry in plan:
                    with progress.stage(entry[0]):
                        t0 = time.perf_counter()
                        ran = run_stage(*entry[1:], preset, root, results, progress.log, quiet, backend, address,
                                        split)
                        record(entry, ran, time.perf_counter() - t0)
    finally:
        progress.close()
    return timings, all_timings


def run_study(tasks: list[str], preset: Preset, root: str | Path = "runs/demo", results: str | Path | None = None,
              log=print, stages: tuple[str, ...] = STAGES, quiet: bool = False,
              methods: tuple[str, ...] = tuple(EVALS), backend: str = "local", address: str | None = None,
              split: str = "dev", lanes: int | None = None) -> dict:
    """Run (or resume) the study; returns {"report": path, "results": folder of the cells, "timings": this
    run's stage seconds, "all_timings": every run's (also in ``<root>/timings.json``), "summaries": {...}, "curve": the budget curve's
    folder or None}.

    ``stages`` (a subset of :data:`STAGES`) runs only those stages, e.g. ("collect", "train") to train now and
    evaluate later (a later stage needs the earlier ones' outputs on disk). The report covers whatever
    results exist. ``methods`` (a subset of :data:`EVALS`) evaluates only those and trains only the runs they
    need (:func:`runs_for`). ``backend`` / ``address``: where the evaluation cells run (``"ray"``: every cell
    through TorchRL's RayCollector on one Ray cluster connection, ``evaluation.ray_backend``). ``split``: the
    evaluation seeds' set (``dev``, or ``test`` for final tables; a results folder of the other split is not
    reused: :func:`_results_complete`). One overall progress line (``admitdiff.progress``) shows the stages done, the elapsed time
    and the time left; ``quiet`` also turns off each stage's own bars and the third-party messages a user can
    do nothing about (``admitdiff demo``). ``lanes``: how many stages run side by side, each in its own
    process on its share of the cores (``admitdiff.schedule``; None: ``Preset.lanes``)."""
    bad = sorted(set(stages) - set(STAGES))
    if bad or not stages:
        raise UserError(f"stages must be a non-empty subset of {list(STAGES)}, got {list(stages)}")
    from admitdiff.evaluation.report import build_report

    if quiet:
        quiet_third_party()
    root = Path(root)
    # the test split's cells never share a folder with the development ones
    results = Path(results) if results else root / ("results" if split == "dev" else f"results_{split}")
    plan = _pending(tasks, preset, root, results, tuple(stages), tuple(methods), split)
    timings, all_timings = _run_plan(plan, preset, root, results, log, quiet, backend, address, split,
                                     preset.lanes if lanes is None else lanes)
    cell = lambda t, m: results / f"{keys.task_slug(t)}_{m}" / "summary.json"  # noqa: E731
    summaries = {f"{t}/{m}": json.loads(cell(t, m).read_text()) for t in tasks for m in EVALS if cell(t, m).is_file()}
    report = build_report([results], results / "report")   # lists what is missing when a stage was left out
    curve = curve_dir(results)
    if "curve" in stages:
        copy_final_points(tasks, preset, results, curve, methods)
    res_curve = str(curve) if curve.is_dir() else None
    return {"report": str(report), "results": str(results), "timings": timings, "all_timings": all_timings,
            "summaries": summaries, "curve": res_curve}
