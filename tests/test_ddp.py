"""Data-parallel training (Lightning DDP, gloo on CPU, 2 processes): docs/distributed.md, ``training.distributed``.

In process (fast): the global-batch randomness (``models.rng.GlobalBatchRNG``) slices one stream, so two ranks of
batch B compute the losses one process computes on the global batch of 2 B; the DataModule's ranks draw disjoint
windows of one global draw (with and without DataLoader workers).

Subprocesses (``tests/ddp_fit.py`` and the CLI; Lightning's launcher re-runs the command for rank 1):
* a tiny teacher trains 6 steps on 2 ranks of batch 8 and in one process of batch 16: every step the ranks' windows
  are disjoint and together are the single process's windows in its order; the weights (online, EMA) are identical
  on both ranks; rank 0 alone exports, and the export equals the single process's within the float32 tolerance
  below;
* the CTM student on 2 ranks (with 2 DataLoader workers each): disjoint windows, the target network, the EMA and
  the student identical on both ranks;
* ``admitdiff fit ... --trainer.strategy ddp --trainer.devices 2``: one export, resumes from its last checkpoint on 2
  ranks; a resume on 1 is refused in one line with exit status 2.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from safetensors.torch import load_file

from admitdiff import keys
from admitdiff.models import rng
from admitdiff.models.encoders import random_crop
from admitdiff.models.rng import GlobalBatchRNG
from admitdiff.training.datamodule import WindowDataModule
from admitdiff.training.export import MODEL_FILE, export_policy, is_exported, load_policy
from admitdiff.training.modules import DDPMModule, StudentModule, TeacherModule
from admitdiff.training.resume import checkpoint_step, checkpoint_world_size, read_tracking
from training_helpers import LOWDIM_KEYS, make_store, tiny_config

REPO = Path(__file__).resolve().parents[1]
SCRIPT = Path(__file__).resolve().parent / "ddp_fit.py"
B, RANKS, STEPS, LR = 8, 2, 6, 1e-3      # per-rank batch, ranks, optimizer steps, learning rate (ddp_fit.py)
# float32, single process (batch 16) vs 2 ranks (batch 8), 6 AdamW steps at lr 1e-3: all but a handful of the ~1.1 M
# exported weights agree to 1e-6 (measured: 44 teacher elements above 1e-6, max 1.1e-4; the same runs in float64
# agree to 7e-15, so the equivalence is exact up to the float order of the gradient sums). The few are weights
# whose gradient is ~0: Adam divides it by its own running RMS, so a float32 rounding difference can flip the sign
# of a step of size ~lr. Tolerance: at most 0.1 % of the elements beyond 1e-6 (measured 0.004 %), none beyond lr.
FEW, SMALL = 1e-3, 1e-6


@pytest.fixture(scope="module")
def store_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("store") / "drawer"
    make_store(root, n_episodes=4, n_steps=24)     # 3 training episodes x 17 windows = 51 windows, >= 2 x B x 3
    return root


def _env() -> dict[str, str]:
    env = dict(os.environ, WANDB_MODE="offline", WANDB_SILENT="true")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _fit(store: Path, out: Path, devices: int, batch: int, *extra: str) -> list[dict]:
    res = subprocess.run([sys.executable, str(SCRIPT), "--store", str(store), "--out", str(out), "--devices",
                          str(devices), "--batch", str(batch), "--steps", str(STEPS), "--lr", str(LR), *extra],
                         cwd=out.parent, env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return [torch.load(out / f"rank{r}.pt", weights_only=False) for r in range(devices)]


def _assert_disjoint_global_batches(ranks: list[dict], single: dict | None = None) -> None:
    """Every step: B windows per rank, no window on two ranks (nor twice in the step); with ``single``, the ranks'
    windows in rank order are the single process's windows of that step."""
    steps = list(zip(*(r["windows"] for r in ranks)))
    assert len(steps) == STEPS
    for i, per_rank in enumerate(steps):
        union = [w for windows in per_rank for w in windows]
        assert [len(w) for w in per_rank] == [B] * RANKS and len(set(union)) == RANKS * B, (i, per_rank)
        if single is not None:
            assert union == single["windows"][i], i


def _assert_close_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    diff = torch.cat([(a[k].double() - b[k].double()).abs().flatten() for k in a])
    assert (diff > SMALL).double().mean() <= FEW and float(diff.max()) <= LR, (int((diff > SMALL).sum()),
                                                                                float(diff.max()))


# ---- in process: one global stream, sliced ----------------------------------------------------------------
def test_global_batch_draws_are_slices_of_one_draw():
    def gen():
        return torch.Generator().manual_seed(3)

    full = rng.randn((2 * 4, 5), gen())
    assert torch.equal(torch.cat([rng.randn((4, 5), GlobalBatchRNG(gen(), r, 2)) for r in range(2)]), full)
    cols = rng.rand((3, 2 * 4), gen(), dim=1)                     # CTM's (3, B) times: the batch on axis 1
    assert torch.equal(torch.cat([rng.rand((3, 4), GlobalBatchRNG(gen(), r, 2), dim=1) for r in range(2)], 1), cols)
    images = torch.arange(8 * 2 * 3 * 10 * 10, dtype=torch.float32).reshape(8 * 2, 3, 10, 10)   # (B To, C, H, W)
    crops = [random_crop(images[r * 8:(r + 1) * 8], (6, 6), GlobalBatchRNG(gen(), r, 2)) for r in range(2)]
    assert torch.equal(torch.cat(crops), random_crop(images, (6, 6), gen()))
    with pytest.raises(ValueError, match="rank"):
        GlobalBatchRNG(gen(), 2, 2)


def _modules(store_root: Path, tmp_path: Path):
    teacher = TeacherModule(tiny_config(sampler="teacher"))
    dm = WindowDataModule(str(store_root), LOWDIM_KEYS, batch_size=2 * B)
    dm.setup("fit")
    teacher.fit_stats(dm.stats)
    student = StudentModule(str(export_policy(teacher.ema_policy, dm.stats, tmp_path / "teacher")))
    dp = DDPMModule(tiny_config(method="dp"))
    dp.fit_stats(dm.stats)
    return dm, {"teacher": teacher, "student": student, "dp": dp}


def test_two_ranks_compute_the_loss_of_the_global_batch(store_root, tmp_path):
    """Every loss (EDM, CTM + DSM, DDPM) of the global batch of 2 B is the mean of the two ranks' losses on their B
    (float64: to 1e-12); drawing from per-rank generators instead gives another loss (the check can fail)."""
    dm, modules = _modules(store_root, tmp_path)
    batch = dm.train_buffer.windows(torch.arange(2 * B))            # float32 windows; the modules cast them
    for name, module in modules.items():
        module.double().train()

        def loss(b, g):
            with torch.no_grad():
                return module.compute_losses(module.online, b, g)["loss"]

        full = loss(batch, GlobalBatchRNG(torch.Generator().manual_seed(5)))
        ranks = [loss(batch[r * B:(r + 1) * B], GlobalBatchRNG(torch.Generator().manual_seed(5), r, 2))
                 for r in range(2)]
        torch.testing.assert_close(sum(ranks) / 2, full, rtol=1e-12, atol=0, msg=name)
        own = [loss(batch[r * B:(r + 1) * B], torch.Generator().manual_seed(5 + r)) for r in range(2)]
        assert abs(float(sum(own) / 2 - full)) > 1e-6, name


def _fake_trainer(rank: int, world: int) -> SimpleNamespace:
    return SimpleNamespace(global_rank=rank, world_size=world,
                           strategy=SimpleNamespace(broadcast=lambda obj, src=0: obj))


@pytest.mark.parametrize("workers", [0, 2])
def test_datamodule_ranks_draw_disjoint_slices_of_the_single_process_batches(store_root, workers):
    def batches(rank: int, world: int) -> list[list[tuple]]:
        torch.manual_seed(11)
        dm = WindowDataModule(str(store_root), LOWDIM_KEYS, batch_size=2 * B // world, num_workers=workers)
        dm.trainer = _fake_trainer(rank, world)
        dm.setup("fit")
        loader = dm.train_dataloader()
        assert len(loader) == -(-dm.train_buffer.num_windows // (2 * B))     # ceil(windows / (B x ranks))
        return [[(int(e), tuple(s)) for e, s in zip(b[keys.EPISODE].tolist(), b[keys.STEP].tolist())]
                for b in itertools.chain(loader, loader)]                # two epochs: the stream goes on

    single, ranks = batches(0, 1), [batches(r, 2) for r in range(2)]
    assert len(single) == len(ranks[0]) == len(ranks[1]) == 8
    for i, (whole, r0, r1) in enumerate(zip(single, *ranks)):
        assert len(set(whole)) == 2 * B and not set(r0) & set(r1) and r0 + r1 == whole, i


def test_a_global_batch_beyond_the_windows_repeats_each_at_most_ceil_times(store_root):
    dm = WindowDataModule(str(store_root), LOWDIM_KEYS, batch_size=40)
    dm.trainer = _fake_trainer(1, 2)
    dm.setup("fit")
    with pytest.warns(UserWarning, match="exceeds the 51 training windows"):
        dm.train_dataloader()
    drawn = dm.train_buffer.sampler.global_batch(80)                 # 80 of 51 windows: two permutations
    assert torch.bincount(drawn, minlength=51).max() == 2 and set(drawn[:51].tolist()) == set(range(51))


# ---- two processes -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def teacher_runs(store_root, tmp_path_factory):
    """One process of batch 2 B, and 2 DDP ranks of batch B (each rank seeded differently: they agree on rank 0's
    seed, ``distributed.shared_seed``)."""
    root = tmp_path_factory.mktemp("teacher")
    single = _fit(store_root, root / "single", 1, RANKS * B)[0]
    ranks = _fit(store_root, root / "ddp", RANKS, B, "--skew-seed")
    return root, single, ranks


def test_ddp_teacher_ranks_agree_and_match_one_process_of_the_global_batch(teacher_runs):
    root, single, ranks = teacher_runs
    _assert_disjoint_global_batches(ranks, single)
    r0, r1 = ranks
    assert r0["world_size"] == RANKS and r0["global_step"] == r1["global_step"] == STEPS
    for k in r0["state"]:                                             # online, EMA: bit for bit on both ranks
        assert torch.equal(r0["state"][k], r1["state"][k]), k
    assert [r["exports"] for r in ranks] == [1, 0] and single["exports"] == 1   # the export: rank 0 alone
    _assert_close_weights(load_file(root / "single" / "export" / MODEL_FILE),
                          load_file(root / "ddp" / "export" / MODEL_FILE))
    online = [{k: v for k, v in s.items() if k.startswith("teacher.")} for s in (single["state"], r0["state"])]
    _assert_close_weights(*online)


def test_ddp_student_target_network_stays_identical_across_ranks(teacher_runs, store_root):
    root, _, _ = teacher_runs
    ranks = _fit(store_root, root / "student", RANKS, B, "--module", "student", "--teacher",
                 str(root / "single" / "export"), "--workers", "2")
    _assert_disjoint_global_batches(ranks)
    r0, r1 = ranks
    for prefix in ("student_target.", "student_ema.", "student."):
        names = [k for k in r0["state"] if k.startswith(prefix)]
        assert names and all(torch.equal(r0["state"][k], r1["state"][k]) for k in names), prefix
    start = load_policy(root / "single" / "export").state_dict()      # the target moved away from the teacher
    assert any(not torch.equal(r0["state"][f"student_target.{k}"], v) for k, v in start.items()
               if f"student_target.{k}" in r0["state"])


# ---- the CLI -----------------------------------------------------------------------------------------------
def _experiment(tmp_path: Path, store_root: Path) -> Path:
    trainer = yaml.safe_load((REPO / "conf" / "trainer" / "default.yaml").read_text())
    trainer["callbacks"][0]["init_args"]["every_n_train_steps"] = 2
    trainer.update(enable_progress_bar=False, log_every_n_steps=1, enable_model_summary=False)
    (tmp_path / "trainer.yaml").write_text(yaml.safe_dump(trainer))
    cfg = {"trainer": "trainer.yaml",
           "model": {"class_path": "admitdiff.training.modules.TeacherModule",
                     "init_args": {"policy": tiny_config(sampler="teacher").to_dict(), "optim": {"warmup_steps": 1}}},
           "data": {"data_root": str(store_root), "obs_keys": LOWDIM_KEYS, "batch_size": B, "val_fraction": 0.25}}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _admitdiff(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "admitdiff", *args], cwd=tmp_path, env=_env(), capture_output=True,
                          text=True, timeout=300)


def test_cli_ddp_fit_exports_once_resumes_and_refuses_another_world_size(store_root, tmp_path):
    run = tmp_path / "run"
    args = ["fit", "-c", str(_experiment(tmp_path, store_root)), "-c", str(REPO / "conf" / "trainer" / "logger_csv.yaml"),
            "--run_dir", str(run), "--trainer.accelerator", "cpu"]
    ddp = ["--trainer.strategy", "ddp", "--trainer.devices", str(RANKS)]
    first = _admitdiff(tmp_path, *args, *ddp, "--trainer.max_steps", "4")
    assert first.returncode == 0, first.stderr[-3000:]
    out = first.stdout + first.stderr
    assert "GLOBAL_RANK: 1" in out and out.count("exported policy to") == 1
    assert [p.parent for p in run.rglob("manifest.json")] == [run / "export"] and is_exported(run / "export")
    ckpt = run / "checkpoints" / "last.ckpt"
    assert checkpoint_step(ckpt) == 4 and checkpoint_world_size(ckpt) == RANKS

    resumed = _admitdiff(tmp_path, *args, *ddp, "--trainer.max_steps", "6", "--ckpt_path", "last")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "(step 4)" in resumed.stdout + resumed.stderr and checkpoint_step(ckpt) == 6
    assert read_tracking(run) == {"admitdiff.training.loggers.CSVLogger": 0}
    assert [p.name for p in (run / "lightning_logs").iterdir()] == ["version_0"]     # one tracking run, rank 0's
    assert load_policy(run / "export").config.sampler == "teacher"

    other = _admitdiff(tmp_path, *args, "--trainer.devices", "1", "--trainer.max_steps", "8", "--ckpt_path", "last")
    lines = other.stderr.strip().splitlines()
    assert other.returncode == 2 and "Traceback" not in other.stderr, other.stderr[-3000:]
    assert lines[-1].startswith("admitdiff fit: error: ") and "trained on 2 processes" in lines[-1] \
        and "this fit runs 1" in lines[-1], lines[-1]
    assert checkpoint_step(ckpt) == 6


def test_per_row_cpu_generators_draw_the_same_noise_for_any_target_device():
    """The evaluation's per-episode generators are CPU generators; a policy on another device gets the CPU draws
    moved there (``meta`` stands in for a GPU here; for CUDA torch refuses a CPU generator, which is why the
    draw is made on the generator's device)."""
    gens = lambda: [torch.Generator().manual_seed(s) for s in (3, 4)]    # noqa: E731
    want = torch.stack([torch.randn(5, 2, generator=g) for g in gens()])
    torch.testing.assert_close(rng.randn((2, 5, 2), gens()), want, rtol=0, atol=0)
    torch.testing.assert_close(rng.randn((2, 5, 2), gens(), device="cpu"), want, rtol=0, atol=0)
    moved = rng.randn((2, 5, 2), gens(), device="meta")
    assert moved.device.type == "meta" and moved.shape == (2, 5, 2)
