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
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from admitdiff import keys
from admitdiff.errors import UserError
from admitdiff.progress import Stage, StudyProgress, quiet_third_party, stage_weight

# training runs: name -> (experiment file suffix, needs force obs, teacher run it distills from)
TRAININGS = {
    "admitdiff_teacher": ("admitdiff_teacher", None),
    "admitdiff_student": ("admitdiff_student", "admitdiff_teacher"),
    "dp": ("dp", None),
    "cp_teacher": ("cp_teacher", None),
    "cp_student": ("cp_student", "cp_teacher"),
}
# the teachers whose intermediate checkpoints the budget curve distils (success against teacher steps)
CURVE_TEACHERS = ("admitdiff_teacher", "cp_teacher")
# evaluation cells: method -> (training run whose export is evaluated, execution mode)
EVALS = {
    "dp": ("dp", "position"),
    "cp": ("cp_student", "position"),
    "admitdiff_wo_fc": ("admitdiff_student", "position"),
    "admitdiff": ("admitdiff_student", "admittance"),
}


# The CPU presets' image encoder (tools/bench_train.py --sections encoders, docs/results.md "Choosing the CPU image
# encoder"): a 3-stage ResNet of one BasicBlock per stage, widths 16-32-64 (86k parameters per camera, ResNet-18
# has 11.2M), on the 84 px crops of the 96 px images, spatial-softmax head. One teacher training step at batch 64
# with the drawer's camera: 4.7 ms per sample vs 45.3 for ResNet-18 on this 2-core CPU (9.6x, one run).
VISION_CPU_ENCODER = {"widths": (16, 32, 64), "blocks": (1, 1, 1)}


@dataclass
class Preset:
    """How much of everything a study does. ``demo`` was sized for ~20 minutes on a 2-core CPU (low-dim; from cameras it
    takes ~55, docs/results.md); ``full`` is the paper's
    protocol scaled to what the policy needs (50 demonstrations, 20 trials)."""

    name: str
    episodes: int = 50               # demonstrations per task
    trials: int = 20                 # evaluation episodes per method on the development seeds
    test_trials: int = 50            # ... on the held-out test seeds (the final tables: Wilson ~ +-13 points)
    # DP's sampler at evaluation: its training's 100-step ancestral DDPM. Deterministic DDIM in 16 steps (as
    # Diffusion Policy samples on its real robots, `admitdiff eval --dp-inference ddim --num-steps 16`) cost the
    # same door network 26 of 50 held-out successes (10 vs 36; docs/results.md, "DP's sampler"), so the tables
    # give DP the sampler it was trained for, at 2.2x the evaluation time
    dp_inference: str = "ancestral"
    dp_num_steps: int = 100
    # how every method's chunks are executed (issue 23; the same for all methods, so the tables compare
    # policies, not execution): the first ``execute_points`` points of each chunk (None: all Ta), and ACT's
    # temporal ensembling with decay ``ensemble`` (None: off). Both None is the paper's execution (the `full`
    # preset). The CPU presets execute 3 points and ensemble (m = 0.01, ACT's): on the drawer, three AdmitDiff
    # students (the long budget's, and two of the demo budget) went from 20, 9, 13 to 20, 19, 17 successes of
    # 20 with 3-5x less chatter (docs/results.md, issue 23)
    execute_points: int | None = 3
    ensemble: float | None = 0.01
    workers: int = 2                 # collection and evaluation processes
    # DP's evaluation cell only (None: ``workers``): its 100-step sampler makes the cell network-bound, and one
    # batched forward pass over more envs costs little more (8 envs on the 2 cores ran 1.56x the episodes per
    # minute of 2: docs/bench/issue18/dp_workers_insertion.json). An episode's world seed and sampler noise do
    # not depend on the worker count (``rollout.run_episodes``). Local backend only; ``--workers`` sets every cell's
    dp_workers: int | None = None
    steps: dict[str, int] = field(default_factory=lambda: {"admitdiff_teacher": 3000, "admitdiff_student": 1500,
                                                           "dp": 3000, "cp_teacher": 3000, "cp_student": 1500})
    batch_size: int = 128
    # observations: False (the main setting, issue 19) = the task's cameras + proprioception (+ the wrench for
    # AdmitDiff), no simulator object state; True = object state instead of images (the cheaper option)
    low_dim: bool = True
    # image encoder overrides (EncoderConfig fields) of the vision setting; {} = the paper's ResNet-18
    vision_encoder: dict = field(default_factory=lambda: dict(VISION_CPU_ENCODER))
    unet_down_dims: tuple[int, ...] = (64, 128, 256)
    lowdim_hidden_dim: int = 128
    lowdim_feature_dim: int = 64
    warmup_steps: int = 100
    lr: float = 3e-4
    logger: str = "wandb"            # wandb (offline) | csv | tensorboard
    # intermediate sigmas of the students' sampling chain (CTMConfig.sample_sigmas); () = the paper's one step
    student_sample_sigmas: tuple[float, ...] = ()
    # keep the teachers' checkpoint every this many steps (<run_dir>/checkpoints/step=N.ckpt; None: only the
    # resume point): the budget curve distils and evaluates a student from each (``pipeline_curve``)
    keep_teacher_every: int | None = None
    # LightningCLI's seed_everything of every training run (weights' init, window sampling, noise draws): 0 is
    # what every published training used; another value gives an independent training of the same preset, to
    # see how much of a cell is the training's luck (two demo-preset students differed by 1.3x in chatter)
    train_seed: int = 0

    def with_workers(self, workers: int) -> "Preset":
        """This preset with ``workers`` processes for collection and for every evaluation cell, DP's too (a
        user's ``--workers``: their machine, not the CPU presets' DP batching)."""
        return dataclasses.replace(self, workers=workers, dp_workers=None)

    def trials_for(self, split: str) -> int:
        """Evaluation episodes per cell on ``split``: ``test_trials`` on the held-out test seeds, else ``trials``."""
        return self.test_trials if split == "test" else self.trials

    def __post_init__(self) -> None:
        for k in self.steps:
            if k not in TRAININGS:
                raise ValueError(f"Preset.steps: unknown training run {k!r}; choices are {list(TRAININGS)}")
        if self.logger not in ("wandb", "csv", "tensorboard"):
            raise ValueError(f"Preset.logger must be wandb, csv or tensorboard, got {self.logger!r}")
        if self.episodes < 1 or self.trials < 1 or self.test_trials < 1 or self.workers < 1 or \
                (self.dp_workers is not None and self.dp_workers < 1):
            raise ValueError("Preset.episodes, trials, test_trials, workers and dp_workers must be >= 1")
        if (self.execute_points is not None and self.execute_points < 1) or \
                (self.ensemble is not None and not self.ensemble >= 0):
            raise ValueError(f"Preset.execute_points must be >= 1 and ensemble >= 0 (or None), got "
                             f"{self.execute_points!r}, {self.ensemble!r}")
        if self.keep_teacher_every is not None and self.keep_teacher_every < 1:
            raise ValueError(f"Preset.keep_teacher_every must be >= 1 or None, got {self.keep_teacher_every!r}")
        if not isinstance(self.train_seed, int) or isinstance(self.train_seed, bool) or self.train_seed < 0:
            raise ValueError(f"Preset.train_seed must be an integer >= 0, got {self.train_seed!r}")
        if self.dp_inference not in ("ancestral", "ddim") or self.dp_num_steps < 1:
            raise ValueError(f"Preset.dp_inference must be ancestral or ddim and dp_num_steps >= 1, got "
                             f"{self.dp_inference!r}, {self.dp_num_steps}")


PRESETS = {
    # sized to ~20 min on a quiet 2-core CPU (per-stage timings are printed and written to the report)
    # (measured: docs/results.md). Every method gets the same budget: 2000 steps for each teacher and DP, 400
    # distillation steps for each student, lr 1e-3 (small networks, short cosine schedule). In 400 CTM steps
    # the one-step jump gets from the teacher's sigma_max denoiser (14.7 mm mean position error on the
    # training windows) to 9.2 mm; a two-step chain sigma_max -> 0.5 -> sigma_min reaches 6.3 mm (the
    # 100-step teacher: 6.5 mm), and succeeds more often in closed loop (drawer, n = 10: AdmitDiff 10/10 vs
    # 8/10, CP 10/10 vs 9/10), so both students (CP and AdmitDiff) sample with the two-step chain here;
    # the full preset keeps the paper's single step.
    "demo": Preset("demo", episodes=40, trials=10, batch_size=64, unet_down_dims=(32, 64, 128), lr=1e-3,
                   steps={"admitdiff_teacher": 2000, "admitdiff_student": 400, "dp": 2000,
                          "cp_teacher": 2000, "cp_student": 400}, student_sample_sigmas=(0.5,)),
    "smoke": Preset("smoke", episodes=2, trials=2, test_trials=2, workers=1, dp_workers=2, batch_size=32,
                    unet_down_dims=(16, 32), lowdim_hidden_dim=16, lowdim_feature_dim=8, warmup_steps=2, logger="csv",
                    vision_encoder={"widths": (8, 16), "blocks": (1, 1), "num_keypoints": 8, "image_feature_dim": 16},
                    steps={"admitdiff_teacher": 4, "admitdiff_student": 2, "dp": 4, "cp_teacher": 4,
                           "cp_student": 2}),
    "full": Preset("full", execute_points=None, ensemble=None, vision_encoder={}),
}
# the five-task study on the 2-core CPU (tools/reproduce.py's default): the demo's networks and budget, the
# paper's protocol of 50 demonstrations and 20 trials per method; DP's cells on 8 envs (``Preset.dp_workers``)
PRESETS["study"] = dataclasses.replace(PRESETS["demo"], name="study", episodes=50, trials=20, dp_workers=8,
                                       steps=dict(PRESETS["demo"].steps))
# the study with 3x the steps for every teacher and DP (students unchanged): on insertion the AdmitDiff teacher at
# 6000 steps took its student from 0 to 40 % (docs/results.md); ~30 min of training per task on 2 cores
PRESETS["long"] = dataclasses.replace(PRESETS["study"], name="long",
                                      steps={**PRESETS["study"].steps, "admitdiff_teacher": 6000, "dp": 6000,
                                             "cp_teacher": 6000}, keep_teacher_every=2000)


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


def _results_complete(path: Path, trials: int, split: str = "dev") -> bool:
    """A results folder with at least ``trials`` episodes of the evaluation split ``split`` (results written
    before splits existed count as ``dev``)."""
    s, m = path / "summary.json", path / "meta.json"
    if not (s.is_file() and json.loads(s.read_text()).get("trials", 0) >= trials):
        return False
    return (json.loads(m.read_text()).get("split", "dev") if m.is_file() else "dev") == split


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
            if not _results_complete(results / f"{slug}_{method}", trials, split):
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
            if not _results_complete(curve / curve_cell(task, method, n), trials, split):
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
                   address, split)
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


def _run_stage(kind: str, task: str, name: str, preset: Preset, root: Path, results: Path, log, quiet: bool,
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
        if _results_complete(out, preset.trials_for(split), split):   # finished since the stages were planned
            log(f"[{task}] {name}: {out} is complete already, not evaluated again")
            return True
        if not _has_export(runs_root / run):  # only without the train stage
            log(f"[{task}] not evaluating {name}: {runs_root / run} has no export (train it first)")
            return False
        _evaluate_cell(task, name, runs_root / run / "export", preset, out, quiet, backend, address, split)
    return True


def _evaluate_cell(task: str, method: str, export: Path, preset: Preset, out: Path, quiet: bool, backend: str,
                   address: str | None, split: str) -> None:
    """Evaluate one cell the study's way: the preset's trials and execution for every method, DP's sampler."""
    from admitdiff.evaluation.policy_module import ChunkOptions
    from admitdiff.evaluation.rollout import evaluate

    options = dict(dp_inference=preset.dp_inference, num_steps=preset.dp_num_steps) if method == "dp" else {}
    # every method alike: the preset's execution
    options.update(execution=ChunkOptions(execute_points=preset.execute_points, ensemble=preset.ensemble))
    # DP's own count batches its forward passes over local envs (a Ray worker runs its own policy copy)
    dp_own = method == "dp" and backend == "local" and preset.dp_workers
    workers = preset.dp_workers if dp_own else preset.workers
    evaluate(task, export, mode=EVALS[method][1], workers=workers, device="auto",
             trials=preset.trials_for(split), out=out, video=not keys.is_robosuite(task),
             progress=not quiet, backend=backend, address=address, split=split, **options)


def run_study(tasks: list[str], preset: Preset, root: str | Path = "runs/demo", results: str | Path | None = None,
              log=print, stages: tuple[str, ...] = STAGES, quiet: bool = False,
              methods: tuple[str, ...] = tuple(EVALS), backend: str = "local", address: str | None = None,
              split: str = "dev") -> dict:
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
    do nothing about (``admitdiff demo``)."""
    bad = sorted(set(stages) - set(STAGES))
    if bad or not stages:
        raise UserError(f"stages must be a non-empty subset of {list(STAGES)}, got {list(stages)}")
    from admitdiff.fileio import atomic_write_bytes
    from admitdiff.evaluation.report import build_report

    if quiet:
        quiet_third_party()
    root = Path(root)
    # the test split's cells never share a folder with the development ones
    results = Path(results) if results else root / ("results" if split == "dev" else f"results_{split}")
    timings: dict[str, float] = {}
    # stage wall times of every run of this study (a resumed run keeps what the earlier ones measured)
    timings_path = root / "timings.json"
    all_timings: dict[str, float] = json.loads(timings_path.read_text()) if timings_path.is_file() else {}

    def record(stage: str, seconds: float) -> None:
        timings[stage] = all_timings[stage] = round(seconds, 1)
        atomic_write_bytes(timings_path, json.dumps(all_timings, indent=1).encode())

    plan = _pending(tasks, preset, root, results, tuple(stages), tuple(methods), split)
    progress = StudyProgress([p[0] for p in plan], desc=f"study {preset.name}", log=log)
    cluster = contextlib.nullcontext()
    if backend == "ray" and any(p[1] == "eval" for p in plan):
        from admitdiff.evaluation.ray_backend import ray_cluster

        cluster = ray_cluster(address, preset.workers)
    try:
        with cluster:
            for stage, kind, task, name in plan:
                with progress.stage(stage):
                    t0 = time.perf_counter()
                    if _run_stage(kind, task, name, preset, root, results, progress.log, quiet, backend, address,
                                  split):
                        record(f"{task}/{kind}" + (f"/{name}" if name else ""), time.perf_counter() - t0)
    finally:
        progress.close()
    cell = lambda t, m: results / f"{keys.task_slug(t)}_{m}" / "summary.json"  # noqa: E731
    summaries = {f"{t}/{m}": json.loads(cell(t, m).read_text()) for t in tasks for m in EVALS if cell(t, m).is_file()}
    report = build_report([results], results / "report")   # lists what is missing when a stage was left out
    curve = curve_dir(results)
    if "curve" in stages:
        copy_final_points(tasks, preset, results, curve, methods)
    res_curve = str(curve) if curve.is_dir() else None
    return {"report": str(report), "results": str(results), "timings": timings, "all_timings": all_timings,
            "summaries": summaries, "curve": res_curve}
