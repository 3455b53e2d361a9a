"""The study's presets (how much of everything a study does) and the runs and cells they are made of: the
training runs (``TRAININGS``), the evaluation cells (``EVALS``: the paper's Table II rows and their execution
mode), the CPU image encoder, and ``PRESETS`` (demo, smoke, study, long, full). Light at import (only
``admitdiff.keys``): the CLI's argument parser reads the preset names. ``admitdiff.pipeline`` runs them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from admitdiff import keys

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
    """How much of everything a study does. ``demo`` was sized for ~20 minutes on a 2-core CPU (low-dim; from
    cameras it took ~35 one stage at a time, docs/results.md; two stages side by side since, ``lanes``);
    ``full`` is the paper's protocol scaled to what the policy needs (50 demonstrations, 20 trials)."""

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
    # how every method's chunks are executed (issue 23; the same for all methods, per-task options on top:
    # ``task_execution``): the first ``execute_points`` points of each chunk (None: all Ta), and ACT's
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
    # per-task execution on top of ``execute_points``/``ensemble``, chosen on development seeds: task ->
    # {ChunkOptions field: value, "admittance": {AdmittanceConfig field: value}}; {} = every task alike.
    # :meth:`execution_for` says which method gets what; the demonstrations keep the task's config
    task_execution: dict[str, dict] = field(default_factory=dict)
    # LightningCLI's seed_everything of every training run (weights' init, window sampling, noise draws): 0 is
    # what every published training used; another value gives an independent training of the same preset, to
    # see how much of a cell is the training's luck (two demo-preset students differed by 1.3x in chatter)
    train_seed: int = 0
    # stages side by side, each in its own process on cpu_count // lanes threads (``admitdiff.schedule``): two
    # of the demo's trainings side by side on one thread each took 0.68 of the time they took one after the
    # other on two (tools/bench_parallel_train.py, docs/results.md). 1: one stage at a time, as every published
    # study cell was made (a training's sums depend on its thread count, so its network differs slightly)
    lanes: int = 1

    def with_workers(self, workers: int) -> "Preset":
        """This preset with ``workers`` processes for collection and for every evaluation cell, DP's too (a
        user's ``--workers``: their machine, not the CPU presets' DP batching)."""
        return dataclasses.replace(self, workers=workers, dp_workers=None)

    def trials_for(self, split: str) -> int:
        """Evaluation episodes per cell on ``split``: ``test_trials`` on the held-out test seeds, else ``trials``."""
        return self.test_trials if split == "test" else self.trials

    def execution_for(self, task: str, method: str) -> tuple:
        """How ``method``'s cell on ``task`` executes its chunks: (ChunkOptions, admittance overrides). Every
        method gets the preset's execution and the task's ``task_execution`` options, except that DP samples
        once per chunk (its 100-step sampler 64 times would cost ~64x its forward passes per chunk) and the
        admittance fields go to admittance mode only (position mode's force-limit back-off reads the damping,
        so w/o FC, CP and DP run the task's config)."""
        from admitdiff.control.admittance import AdmittanceConfig
        from admitdiff.evaluation.policy_module import ChunkOptions

        extra = dict(self.task_execution.get(task, {}))
        admittance = dict(extra.pop("admittance", {}))
        chunk_fields = {f.name for f in dataclasses.fields(ChunkOptions)} - {"execute_points", "ensemble"}
        bad = sorted(set(extra) - chunk_fields) + sorted(set(admittance) - {f.name for f in
                                                                            dataclasses.fields(AdmittanceConfig)})
        if bad:
            raise ValueError(f"Preset {self.name!r}: task_execution[{task!r}] has unknown field(s) {bad}; "
                             f"ChunkOptions' are {sorted(chunk_fields)}, 'admittance' takes AdmittanceConfig's")
        if method == "dp":
            extra.pop("samples_per_chunk", None)
        admittance = admittance if EVALS[method][1] == "admittance" else {}
        return ChunkOptions(execute_points=self.execute_points, ensemble=self.ensemble, **extra), admittance

    def __post_init__(self) -> None:
        _check_task_execution(self.task_execution)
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
        if not isinstance(self.lanes, int) or isinstance(self.lanes, bool) or self.lanes < 1:
            raise ValueError(f"Preset.lanes must be an integer >= 1, got {self.lanes!r}")
        if not isinstance(self.train_seed, int) or isinstance(self.train_seed, bool) or self.train_seed < 0:
            raise ValueError(f"Preset.train_seed must be an integer >= 0, got {self.train_seed!r}")
        if self.dp_inference not in ("ancestral", "ddim") or self.dp_num_steps < 1:
            raise ValueError(f"Preset.dp_inference must be ancestral or ddim and dp_num_steps >= 1, got "
                             f"{self.dp_inference!r}, {self.dp_num_steps}")


def _check_task_execution(task_execution: dict) -> None:
    """``Preset.task_execution``'s shape checked (ValueError): known tasks, dicts. Its fields are checked where
    they are used (:meth:`Preset.execution_for`: this module imports nothing heavy at load)."""
    for task, options in task_execution.items():
        if task not in keys.ALL_TASKS:
            raise ValueError(f"Preset.task_execution: unknown task {task!r}; choices are {list(keys.ALL_TASKS)}")
        if not isinstance(options, dict) or not isinstance(options.get("admittance", {}), dict):
            raise ValueError(f"Preset.task_execution[{task!r}] must be a dict (its 'admittance' too), got {options!r}")


# The drawer's execution, chosen on development seeds (issue 23; docs/results.md, "cell 22"): the mean of 64
# sampled chunks with the ensemble's weights tapered, and an arm soft off the pull axis (K_yz 100 N/m, B_yz
# 100 N s/m, the paper's 3000 / 550 along x, the pull) whose damper feed-forward is low-passed at 1 Hz. Three
# AdmitDiff trainings on 50 demonstrations: steady-pull RMSE 0.73-0.81 N and chatter 1.4-2.0x the demonstrations'
# at 20/20 each, where the preset's execution alone gave 5.3-6.5 N and 18-26x (3.1-4.5 N^2), also 20/20.
DRAWER_EXECUTION = {"samples_per_chunk": 64, "ensemble_taper": True,
                    "admittance": {"stiffness": [3000.0, 100.0, 100.0], "damping": [550.0, 100.0, 100.0],
                                   "feedforward_cutoff_hz": 1.0}}

PRESETS = {
    # sized to ~20 min on a quiet 2-core CPU (per-stage timings are printed and written to the report)
    # (measured: docs/results.md). Every method gets the same budget: 2000 steps for each teacher and DP, 400
    # distillation steps for each student, lr 1e-3 (small networks, short cosine schedule). In 400 CTM steps
    # the one-step jump gets from the teacher's sigma_max denoiser (14.7 mm mean position error on the
    # training windows) to 9.2 mm; a two-step chain sigma_max -> 0.5 -> sigma_min reaches 6.3 mm (the
    # 100-step teacher: 6.5 mm), and succeeds more often in closed loop (drawer, n = 10: AdmitDiff 10/10 vs
    # 8/10, CP 10/10 vs 9/10), so both students (CP and AdmitDiff) sample with the two-step chain here;
    # the full preset keeps the paper's single step.
    # 50 demonstrations since issue 23 (40 before: two of four trainings met its drawer targets, 50 on three of three)
    # DP's cell on 8 envs as in the study (``dp_workers``): the demo's slowest cell, on its critical path
    "demo": Preset("demo", episodes=50, trials=10, dp_workers=8, task_execution={"drawer": DRAWER_EXECUTION},
                   batch_size=64, unet_down_dims=(32, 64, 128), lr=1e-3,
                   steps={"admitdiff_teacher": 2000, "admitdiff_student": 400, "dp": 2000,
                          "cp_teacher": 2000, "cp_student": 400}, student_sample_sigmas=(0.5,), lanes=2),
    "smoke": Preset("smoke", episodes=2, trials=2, test_trials=2, workers=1, dp_workers=2, batch_size=32,
                    unet_down_dims=(16, 32), lowdim_hidden_dim=16, lowdim_feature_dim=8, warmup_steps=2, logger="csv",
                    vision_encoder={"widths": (8, 16), "blocks": (1, 1), "num_keypoints": 8, "image_feature_dim": 16},
                    steps={"admitdiff_teacher": 4, "admitdiff_student": 2, "dp": 4, "cp_teacher": 4,
                           "cp_student": 2}),
    "full": Preset("full", execute_points=None, ensemble=None, vision_encoder={}),
}
# the five-task study on the 2-core CPU (tools/reproduce.py's default): the demo's networks and budget, the
# paper's protocol of 50 demonstrations and 20 trials per method; DP's cells on 8 envs, the demo's ``dp_workers``
PRESETS["study"] = dataclasses.replace(PRESETS["demo"], name="study", episodes=50, trials=20,
                                       steps=dict(PRESETS["demo"].steps), lanes=1)
# the study with 3x the steps for every teacher and DP (students unchanged): on insertion the AdmitDiff teacher at
# 6000 steps took its student from 0 to 40 % (docs/results.md); ~30 min of training per task on 2 cores
PRESETS["long"] = dataclasses.replace(PRESETS["study"], name="long",
                                      steps={**PRESETS["study"].steps, "admitdiff_teacher": 6000, "dp": 6000,
                                             "cp_teacher": 6000}, keep_teacher_every=2000)
