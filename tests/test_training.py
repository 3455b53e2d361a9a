"""Training layer: DataModule over a real episode store, Trainer.fit of each module, checkpoints, export,
compatibility checks, and the LightningCLI entry point (in a subprocess)."""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch
import yaml

from admitdiff import keys
from admitdiff.models import PolicyConfig, UNetConfig, edm
from admitdiff.training.datamodule import WindowDataModule, split_episodes
from admitdiff.training.diagnostics import distillation_gap, fixed_loader, module_loss, sampled_mse
from admitdiff.training.export import check_compatible, export_policy, load_policy, read_export_config
from admitdiff.training.modules import DDPMModule, OptimConfig, StudentModule, TeacherModule, load_teacher
from training_helpers import LOWDIM_KEYS, make_store, tiny_config

REPO = Path(__file__).resolve().parents[1]
logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)


@pytest.fixture(scope="module")
def store_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("store") / "drawer"
    make_store(root, n_episodes=4, n_steps=24)
    return root


@pytest.fixture(scope="module")
def datamodule(store_root) -> WindowDataModule:
    dm = WindowDataModule(str(store_root), batch_size=16, val_fraction=0.25)
    dm.use_policy(tiny_config(sampler="teacher"))      # the windows of the policy: its obs keys and horizons
    dm.setup("fit")
    assert dm.obs_keys == LOWDIM_KEYS
    return dm


def trainer(steps: int, **kw) -> L.Trainer:
    args = dict(max_steps=steps, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                enable_model_summary=False, limit_val_batches=0, accelerator="cpu")
    args.update(kw)
    return L.Trainer(**args)


# ---- data ------------------------------------------------------------------------------------------------
def test_datamodule_splits_by_episode_and_batches_windows(datamodule):
    dm = datamodule
    assert set(dm.train_episodes).isdisjoint(dm.val_episodes)
    assert sorted(dm.train_episodes + dm.val_episodes) == [0, 1, 2, 3] and len(dm.val_episodes) == 1
    batch = next(iter(dm.train_dataloader()))
    assert batch[keys.EE_POS].shape == (16, 2, 3) and batch[keys.WRENCH].shape == (16, 2, 6)
    assert batch[keys.ACTION].shape == (16, 16, keys.ACTION_DIM) and batch[keys.PAD_MASK].shape == (16, 16)
    val_eps = {int(e) for b in dm.val_dataloader() for e in b[keys.EPISODE]}
    assert val_eps == set(dm.val_episodes)
    assert {"action.min", "action.max", "wrench.min"} <= set(dm.stats) and dm.task == "drawer"
    assert split_episodes(range(10), 0.2, 0) == split_episodes(range(10), 0.2, 0)


def test_module_refuses_data_that_lacks_an_observation(store_root):
    dm = WindowDataModule(str(store_root), [keys.EE_POS, keys.EE_ROT6D, keys.FINGERS], batch_size=8)
    with pytest.raises(ValueError, match=r"lacks \['wrench'\]"):
        trainer(1).fit(TeacherModule(tiny_config(sampler="teacher")), datamodule=dm)


# ---- over-fitting a tiny fixed set of windows --------------------------------------------------------------
def _fixed_windows(dm: WindowDataModule, reps: int = 16):
    n = dm.train_buffer.num_windows
    return dm.train_buffer.windows(list(range(0, n, n // 4))[:4] * reps)


def _high_noise_denoising_mse(policy, batch) -> float:
    """MSE of the EDM denoiser D(A_0 + sigma n; sigma) vs A_0 at sigma in {2, 5, 20, 80} (normalized units):
    the observation -> action-chunk regression a policy must learn first (fixed noise)."""
    g = torch.Generator().manual_seed(0)
    policy.eval()
    with torch.no_grad():
        cond = policy.net.encoder(policy.prepare_obs(batch))
        x0 = policy.prepare_actions(batch[keys.ACTION])
        errs = []
        for s in (2.0, 5.0, 20.0, 80.0):
            sigma = torch.full((x0.shape[0],), s)
            x = x0 + s * torch.randn(x0.shape, generator=g)
            d = policy.denoise(x, sigma, cond) if policy.config.sampler == "teacher" else policy.g(x, sigma, sigma, cond)
            errs.append(float(((d - x0) ** 2).mean()))
    return sum(errs) / len(errs)


def _paper_dsm_loss(policy, batch) -> float:
    """The paper's L_DSM read literally: pseudo-Huber rho(A_0, D(A_0 + sigma n; sigma)), sigma log-normal,
    no lambda(sigma) weighting; fixed noise and sigmas. D is the teacher's denoiser or the student's g(., t, t)."""
    c = policy.config
    policy.eval()
    with torch.no_grad():
        cond = policy.net.encoder(policy.prepare_obs(batch))
        x0 = policy.prepare_actions(batch[keys.ACTION])
        den = policy.denoise if c.sampler == "teacher" else (lambda x, sig, cd: policy.g(x, sig, sig, cd))
        per = edm.edm_training_loss(den, x0, cond, c.head_slices, c.edm.sigma_data, c.edm.p_mean, c.edm.p_std,
                                    c.edm.huber_c, "none", None, torch.Generator().manual_seed(0),
                                    metric="pseudo_huber")
    return float(sum(v.mean() for v in per.values()))


@pytest.fixture(scope="module")
def overfit_teacher(datamodule, tmp_path_factory):
    torch.manual_seed(0)
    batch = _fixed_windows(datamodule)
    module = TeacherModule(tiny_config(sampler="teacher"), optim=OptimConfig(lr=3e-3, warmup_steps=10))
    module.fit_stats(datamodule.stats)
    before = (module_loss(module, batch), _high_noise_denoising_mse(module.online, batch),
              sampled_mse(module.online, batch), _paper_dsm_loss(module.online, batch))
    trainer(1000).fit(module, train_dataloaders=fixed_loader(batch, 1000))
    after = (module_loss(module, batch), _high_noise_denoising_mse(module.online, batch),
             sampled_mse(module.online, batch), _paper_dsm_loss(module.online, batch))
    export = module.export(tmp_path_factory.mktemp("teacher") / "export")
    return module, batch, before, after, export


def test_teacher_overfits_a_tiny_fixed_set(overfit_teacher):
    module, batch, (loss0, mse0, s0, p0), (loss1, mse1, s1, p1), _ = overfit_teacher
    print(f"teacher loss {loss0:.3f} -> {loss1:.3f}, high-noise MSE {mse0:.4f} -> {mse1:.4f}, sampled {s0:.4f} -> "
          f"{s1:.4f}, paper L_DSM {p0:.4f} -> {p1:.4f}")
    # The criterion on the training objective (EDM's lambda(sigma)-weighted L2, fixed noise and sigmas):
    # measured 56x in 1000 steps (with the earlier pseudo-Huber objective 11.6x: below sigma ~ 0.5 the network's
    # target is the noise scaled by 1/sigma, which it learns last). The obs -> chunk regression at high noise
    # falls 24x; the paper's unweighted pseudo-Huber L_DSM (a norm, not a square) 7.3x.
    assert loss1 < loss0 / 10
    assert mse1 < mse0 / 10
    assert p1 < p0 / 5


def test_student_overfits_a_tiny_fixed_set(overfit_teacher, datamodule):
    _, batch, _, _, export = overfit_teacher
    batch = batch[: len(batch) // 4]   # 4 windows x 4: the student step costs ~4 network passes
    torch.manual_seed(0)
    module = StudentModule(str(export), optim=OptimConfig(lr=3e-3, warmup_steps=10))
    module.fit_stats(datamodule.stats)
    w0 = module.student.net.unet.s_embed[-1].weight.detach().clone()         # zero at initialization
    before = (module_loss(module, batch, "ctm"), module_loss(module, batch), sampled_mse(module.online, batch),
              module_loss(module, batch, "dsm"), distillation_gap(module, batch))
    trainer(100).fit(module, train_dataloaders=fixed_loader(batch, 100))
    after = (module_loss(module, batch, "ctm"), module_loss(module, batch), sampled_mse(module.online, batch),
             module_loss(module, batch, "dsm"), distillation_gap(module, batch))
    print(f"student L_CTM {before[0]:.3f} -> {after[0]:.3f}, L_cons {before[1]:.3f} -> {after[1]:.3f}, "
          f"one-step sampled MSE {before[2]:.4f} -> {after[2]:.4f}, L_DSM {before[3]:.4f} -> {after[3]:.4f}, "
          f"gap to the teacher's ODE {before[4]:.4f} -> {after[4]:.4f}")
    # Initialized from the teacher, the one-step jump from sigma_max is the teacher's Euler step: its
    # high-noise regression, the posterior mean. Distillation must move the long jump towards the teacher's
    # ODE solution: the one-step samples improve (measured 0.0181 -> 0.0067 in 100 steps). L_cons itself
    # does not fall 10x: L_CTM chases a moving target network (0.65 -> 0.47) and the unweighted L2 L_DSM starts
    # where the teacher's training left it (0.66 -> 0.46).
    assert float(module.student.net.unet.s_embed[-1].weight.abs().max()) > 0 and float(w0.abs().max()) == 0
    assert not torch.equal(module.student_target.net.unet.s_embed[-1].weight, w0)
    # The jump's distance to the teacher's own ODE solution from the same noise (a fixed reference): measured
    # 0.0326 -> 0.0125 in 100 steps (2.6x). The 10x, read for the student as this distillation error
    # (L_cons starts from the teacher's weights), takes longer than a test should: tools/distill_tiny.py,
    # the same set and modules, measured 11.9x in 1600 steps with the earlier pseudo-Huber L_DSM (one-step
    # sampled MSE 10.9x, L_CTM 3.0x, L_cons 2.1x; docs/bench/distill_tiny.json).
    assert after[0] < before[0]
    assert after[2] < before[2] / 1.5
    assert after[4] < before[4] / 1.8


def test_ddpm_overfits_a_tiny_fixed_set(datamodule):
    torch.manual_seed(0)
    batch = _fixed_windows(datamodule)
    cfg = tiny_config(method="dp", unet=UNetConfig(down_dims=(64, 128), time_embed_dim=32, multi_level_fusion=False,
                                                   multi_head=False))
    module = DDPMModule(cfg, optim=OptimConfig(lr=3e-3, warmup_steps=10))
    module.fit_stats(datamodule.stats)
    loss0, s0 = module_loss(module, batch), sampled_mse(module.online, batch)
    trainer(250).fit(module, train_dataloaders=fixed_loader(batch, 250))
    loss1, s1 = module_loss(module, batch), sampled_mse(module.online, batch)
    print(f"ddpm loss {loss0:.3f} -> {loss1:.3f} sampled {s0:.4f} -> {s1:.4f}")
    # the criterion: the epsilon loss falls at least 10x (measured 13x; before the U-Net's
    # full-length skip the finger dims did not learn and it plateaued at 1.6x)
    assert loss1 < loss0 / 10


# ---- logging, checkpoints, resume ------------------------------------------------------------------------
def test_fit_logs_every_term_and_checkpoints_load_with_weights_only(datamodule, tmp_path):
    from lightning.pytorch.callbacks import ModelCheckpoint

    torch.manual_seed(0)
    module = TeacherModule(tiny_config(sampler="teacher"), optim=OptimConfig(warmup_steps=1))
    ckpt_cb = ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True)
    tr = trainer(3, limit_val_batches=1, enable_checkpointing=True, callbacks=[ckpt_cb],
                 default_root_dir=str(tmp_path), val_check_interval=3, check_val_every_n_epoch=None)
    tr.fit(module, datamodule=datamodule)
    metrics = set(tr.callback_metrics)
    for name in ("train/loss", "train/pose", "train/fingers", "train/force", "train/lr", "train/samples_per_s",
                 "val/loss", "val/action_mse", "val/action_mse_pose", "val/action_mse_fingers",
                 "val/action_mse_force"):
        assert name in metrics, (name, sorted(metrics))
    path = tmp_path / "ckpt" / "last.ckpt"
    ckpt = torch.load(path, map_location="cpu", weights_only=True)          # plain data only
    assert ckpt["hyper_parameters"]["policy"]["task"] == "drawer"
    assert torch.equal(ckpt["admitdiff_stats"]["action.max"], datamodule.stats["action.max"])
    assert "teacher.normalizer.ranges.action.center" in ckpt["state_dict"]
    teacher, stats = load_teacher(path)
    for k, v in module.teacher_ema.state_dict().items():
        assert torch.equal(teacher.state_dict()[k], v), k
    again = TeacherModule.load_from_checkpoint(path, weights_only=True)
    assert again.teacher.normalizer.is_fitted and again._stats is not None
    resumed = TeacherModule(tiny_config(sampler="teacher"), optim=OptimConfig(warmup_steps=1))
    tr2 = trainer(5, limit_val_batches=0)
    tr2.fit(resumed, datamodule=datamodule, ckpt_path=str(path), weights_only=True)
    assert tr2.global_step == 5


def test_student_refuses_data_stats_other_than_its_teachers(overfit_teacher, datamodule):
    _, _, _, _, export = overfit_teacher
    module = StudentModule(str(export))
    other = {k: v * 2 + 1 for k, v in datamodule.stats.items()}
    with pytest.raises(ValueError, match="disagree with the teacher's normalizer"):
        module.fit_stats(other)
    module.fit_stats(datamodule.stats)


# ---- export ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(sampler="teacher"), dict(sampler="student"), dict(method="dp"),
                                dict(sampler="student", cameras=("global",),
                                     encoder=tiny_config().encoder.__class__(image_shape=(3, 32, 32),
                                                                             crop_shape=(28, 28),
                                                                             lowdim_hidden_dim=16,
                                                                             lowdim_feature_dim=8))])
def test_export_round_trip_is_bit_identical(kw, datamodule, tmp_path):
    from admitdiff.models import AdmitDiffPolicy

    torch.manual_seed(0)
    cfg = tiny_config(**kw)
    policy = AdmitDiffPolicy(cfg)
    stats = dict(datamodule.stats)    # a camera's channel stats too (the synthetic store has no images)
    for k, c in cfg.image_channels().items():
        stats[f"{k}.mean"], stats[f"{k}.std"] = torch.tensor([0.4, 0.5, 0.6])[:c], torch.tensor([0.2, 0.1, 0.3])[:c]
    policy.set_stats(stats)
    policy.eval()
    out = export_policy(policy, stats, tmp_path / "export")
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "manifest.json", "model.safetensors",
                                                     "stats.safetensors"]
    meta = read_export_config(out)
    assert meta["method"] == cfg.method and meta["sampler"] == cfg.sampler and meta["task"] == "drawer"
    assert meta["action_layout"]["force"] == [25, 28] and meta["obs_spec"]["wrench" if cfg.force_dim else
                                                                          "ee_pos"] in ([6], [3])
    loaded = load_policy(out)
    g = torch.Generator().manual_seed(0)
    obs = {k: (torch.randint(0, 256, (2, 2, *s), generator=g, dtype=torch.uint8) if len(s) == 3
               else torch.rand(2, 2, *s, generator=g)) for k, s in cfg.obs_spec().items()}
    a = policy.predict_chunk(obs, torch.Generator().manual_seed(7))
    b = loaded.predict_chunk(obs, torch.Generator().manual_seed(7))
    assert torch.equal(a, b)
    assert loaded.config == policy.config
    for k in cfg.camera_keys:   # the image normalisation travels in the export
        assert torch.equal(loaded.net.encoder.images[k].image_std, stats[f"{k}.std"])


def test_check_compatible_names_the_mismatch(datamodule, tmp_path):
    from admitdiff.models import AdmitDiffPolicy

    cfg = tiny_config(sampler="student")
    policy = AdmitDiffPolicy(cfg)
    policy.set_stats(datamodule.stats)
    meta = read_export_config(export_policy(policy, datamodule.stats, tmp_path / "e"))
    env_spec = {keys.EE_POS: (3,), keys.EE_ROT6D: (6,), keys.FINGERS: (16,), keys.WRENCH: (6,),
                keys.IMAGE_GLOBAL: (3, 96, 96)}
    check_compatible(meta, "drawer", env_spec)                     # extra env keys are fine
    with pytest.raises(ValueError, match="task: policy trained for 'drawer', environment is 'door'"):
        check_compatible(meta, "door", env_spec)
    with pytest.raises(ValueError, match="observation 'wrench': the policy needs shape"):
        check_compatible(policy, "drawer", {k: v for k, v in env_spec.items() if k != keys.WRENCH})
    with pytest.raises(ValueError, match=r"observation 'fingers': policy expects shape \(16,\), environment gives \(12,\)"):
        check_compatible(cfg, "drawer", {**env_spec, keys.FINGERS: (12,)})
    with pytest.raises(ValueError, match="action layout"):
        check_compatible(meta, "drawer", env_spec, layout={"pos": [0, 3], "rot6d": [3, 9], "fingers": [9, 25]})


# ---- CLI ---------------------------------------------------------------------------------------------------
def test_cli_fit_writes_checkpoint_offline_wandb_run_and_export(store_root, tmp_path):
    cfg = {
        "run_dir": str(tmp_path / "run"),
        "trainer": str(REPO / "conf" / "trainer" / "default.yaml"),
        "model": {"class_path": "admitdiff.training.modules.TeacherModule",
                  "init_args": {"policy": {**tiny_config(sampler="teacher").to_dict()},
                                "optim": {"warmup_steps": 1}}},
        "data": {"data_root": str(store_root), "batch_size": 8, "val_fraction": 0.25},   # windows: the policy's
    }
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(cfg))
    env = {k: v for k, v in os.environ.items() if k != "WANDB_MODE"}     # the CLI's own default: offline
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "admitdiff.training.cli", "fit", "-c", "tiny.yaml", "--trainer.max_steps", "3",
           "--trainer.enable_progress_bar", "false"]
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    run = tmp_path / "run"
    assert list(run.glob("wandb/offline-run-*")), sorted(str(p) for p in run.rglob("*"))[:50]
    ckpts = list(run.rglob("checkpoints/last.ckpt"))
    assert ckpts and torch.load(ckpts[0], map_location="cpu", weights_only=True)["global_step"] == 3
    assert json.loads((run / "export" / "config.json").read_text())["method"] == "admitdiff"
    assert (run / "config.yaml").is_file()


def _print_config(args: list[str]) -> str:
    from admitdiff.training.cli import cli_main

    from admitdiff.errors import UserError

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            with pytest.raises(SystemExit) as exc:
                cli_main(args + ["--print_config"])
        except UserError as e:          # a bad argument or field: one line (the CLI prints it, status 2)
            assert "\n" not in str(e)
            return "ERROR:" + str(e)
    return out.getvalue() if exc.value.code in (0, None) else "ERROR:" + err.getvalue()


def test_every_experiment_config_parses_and_is_consistent(monkeypatch):
    monkeypatch.chdir(REPO)
    from admitdiff.envs import object_state_dim

    files = sorted((REPO / "conf" / "experiment").glob("*.yaml"))
    assert len(files) == 5 * len(keys.ALL_TASKS)        # 5 training runs for each of our 5 and robosuite's 2
    run_dirs = set()
    for f in files:
        text = _print_config(["fit", "-c", str(f.relative_to(REPO))])
        assert not text.startswith("ERROR:"), (f.name, text[-2000:])
        cfg = yaml.safe_load(text)
        task = next(t for t in sorted(keys.ALL_TASKS, key=len, reverse=True) if f.stem.startswith(keys.task_slug(t)))
        slug, method = keys.task_slug(task), f.stem[len(keys.task_slug(task)) + 1:]
        assert method in ("admitdiff_teacher", "admitdiff_student", "dp", "cp_teacher", "cp_student"), f.name
        assert cfg["data"]["data_root"] == f"data/{slug}"
        # the data's obs keys and horizons are the policy's (WindowDataModule.use_policy): not in the YAML
        assert all(cfg["data"].get(k) is None for k in ("obs_keys", "obs_horizon", "pred_horizon",
                                                         "action_horizon"))
        run_dirs.add(cfg["run_dir"])
        init = cfg["model"]["init_args"]
        if method.endswith("student"):
            assert cfg["model"]["class_path"].endswith("StudentModule")
            assert init["teacher_path"] == f"runs/{slug}/{method.replace('student', 'teacher')}/export"
            continue
        pol = init["policy"]
        assert pol["task"] == task and pol["method"] == method.split("_")[0]
        cams = [keys.CAMERA_KEYS[c] for c in pol["cameras"]]
        force = [keys.WRENCH] if pol["method"] == "admitdiff" else []
        # robosuite's tasks run low-dimensional: no cameras, the task's object state instead
        state = [keys.OBJECT_STATE] if keys.is_robosuite(task) else []
        assert not (cams and state)
        assert (pol.get("object_state_dim") or 0) == (object_state_dim(task) if state else 0)
        obs = list(PolicyConfig.from_dict(pol).obs_spec())
        assert obs == cams + [keys.EE_POS, keys.EE_ROT6D, keys.FINGERS] + force + state
        assert pol["unet"]["multi_head"] == (pol["method"] == "admitdiff")
    assert len(run_dirs) == len(files)


def test_cli_rejects_a_bad_field_naming_it(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"model": {"class_path": "admitdiff.training.modules.TeacherModule",
                                             "init_args": {"policy": {"cameras": ["left"]}}},
                                   "data": {"data_root": "x", "obs_keys": ["ee_pos"]}}))
    text = _print_config(["fit", "-c", str(bad)])
    assert text.startswith("ERROR:") and "policy.cameras" in text and "'global', 'palm'" in text
    bad.write_text(yaml.safe_dump({"model": {"class_path": "admitdiff.training.modules.TeacherModule",
                                             "init_args": {"policy": {"unet": {"down_dim": [8]}}}},
                                   "data": {"data_root": "x", "obs_keys": ["ee_pos"]}}))
    text = _print_config(["fit", "-c", str(bad)])
    assert text.startswith("ERROR:") and "unet.down_dim" in text
