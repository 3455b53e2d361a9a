"""Visuomotor policies (issue 19): the image encoder is wired into the conditioning and trains through the real
Lightning module and DataModule; augmentation only in training; object state is no input of a vision policy; the
visuomotor presets observe no simulator-only key."""

from __future__ import annotations

import logging

import lightning as L
import pytest
import torch

from admitdiff import keys
from admitdiff.data import EpisodeStore
from admitdiff.data.stats import compute_stats
from admitdiff.data.store import EpisodeMeta
from admitdiff.data.synthetic import make_episode
from admitdiff.models import EDMConfig, EncoderConfig
from admitdiff.training.datamodule import WindowDataModule
from admitdiff.training.diagnostics import fixed_loader, sampled_mse, tiny_policy_config
from admitdiff.training.modules import OptimConfig, TeacherModule

logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)

SIDE, PATCH, N_EPISODES, N_STEPS = 32, 6, 4, 24
WINDOW_STEP = 6          # the window of every episode taken for the fixed set (its index within the episode)


def vision_config(**kw):
    enc = EncoderConfig(image_shape=(3, SIDE, SIDE), crop_shape=(28, 28), widths=(8, 16), blocks=(1, 1),
                        num_keypoints=8, image_feature_dim=16, lowdim_hidden_dim=32, lowdim_feature_dim=16)
    return tiny_policy_config(**{"cameras": ("global",), "encoder": enc, "edm": EDMConfig(num_steps=10), **kw})


def patch_image(episode: int) -> torch.Tensor:
    """(3, H, W) uint8: a bright square whose ROW says which episode this is (rows 2 + 7 e: the 28 px crops,
    offset 0-4 px, keep the four apart)."""
    img = torch.full((3, SIDE, SIDE), 30, dtype=torch.uint8)
    r = 2 + 7 * episode
    img[:, r:r + PATCH, 13:13 + PATCH] = 220
    return img


def image_only_store(root, object_state_offset: float = 0.0) -> EpisodeStore:
    """Episodes whose low-dimensional observations are all episode 0's but whose actions are their own (the
    synthetic phase 0.3 e): only the global image (``patch_image(e)``) tells the episodes apart. ``object_state``
    differs per episode too, so a policy that read it could also tell them apart."""
    store = EpisodeStore.create(root, "drawer")
    base = make_episode(0, N_STEPS)
    for e in range(N_EPISODES):
        ep = make_episode(e, N_STEPS)
        for k in (keys.EE_POS, keys.EE_ROT6D, keys.FINGERS, keys.WRENCH):
            ep[k] = base[k].clone()
        ep[keys.IMAGE_GLOBAL] = patch_image(e).expand(N_STEPS, 3, SIDE, SIDE).clone()
        ep[keys.OBJECT_STATE] = torch.full((N_STEPS, 3), float(e) + object_state_offset)
        store.append_episode(ep, EpisodeMeta(seed=e, success=True, task="drawer"))
    compute_stats(store)
    return store


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny vision teacher trained on one window per episode (the same step, so the same low-dim obs)."""
    root = tmp_path_factory.mktemp("vision") / "drawer"
    image_only_store(root)
    dm = WindowDataModule(str(root), batch_size=16, val_fraction=0.0)
    cfg = vision_config()
    dm.use_policy(cfg)
    dm.setup("fit")
    assert keys.OBJECT_STATE not in dm.obs_keys and keys.IMAGE_GLOBAL in dm.obs_keys
    per_episode = dm.train_buffer.num_windows // N_EPISODES
    batch = dm.train_buffer.windows([e * per_episode + WINDOW_STEP for e in range(N_EPISODES)] * 8)
    assert sorted(set(batch[keys.EPISODE].tolist())) == list(range(N_EPISODES))
    torch.manual_seed(0)
    module = TeacherModule(cfg, optim=OptimConfig(lr=3e-3, warmup_steps=10))
    module.fit_stats(dm.stats)
    before = sampled_mse(module.online, batch)
    module.train()                 # sampled_mse left it in eval mode: train with the random crops, as a fit does
    L.Trainer(max_steps=600, logger=False, enable_checkpointing=False, enable_progress_bar=False,
              enable_model_summary=False, limit_val_batches=0, accelerator="cpu").fit(
        module, train_dataloaders=fixed_loader(batch, 600))
    return module, batch, before, sampled_mse(module.online, batch)


def _ambiguity_floor(batch, policy) -> float:
    """The best any policy blind to the image can do: every window predicted as the mean over the episodes of
    its (identical) low-dim observation's actions, in the normalized units of ``sampled_mse``."""
    d = policy.config.action_dim
    a = policy.normalizer.normalize(keys.ACTION, batch[keys.ACTION][..., :d])
    return float(((a - a.mean(0, keepdim=True)) ** 2).mean())


@pytest.mark.slow
def test_vision_teacher_overfits_windows_that_only_the_image_tells_apart(trained):
    module, batch, before, after = trained
    floor = _ambiguity_floor(batch, module.online)
    print(f"sampled MSE {before:.4f} -> {after:.4f}; image-blind floor {floor:.4f}")
    # measured: 0.8099 -> 0.0043 (188x), 11x below the image-blind floor 0.0485
    assert after < before / 10
    assert after < floor / 5           # below what the low-dim observations allow: it reads the image


@pytest.mark.slow
def test_swapping_the_image_swaps_the_predicted_episode(trained):
    """Episode 0's observation window with episode 3's image: the chunk is episode 3's actions, not episode 0's."""
    module, batch, _, _ = trained
    policy = module.online.eval()
    episodes = batch[keys.EPISODE]
    i0, i3 = int((episodes == 0).nonzero()[0]), int((episodes == 3).nonzero()[0])
    obs = {k: batch[k][i0:i0 + 1].clone() for k in policy.config.obs_spec()}
    obs[keys.IMAGE_GLOBAL] = batch[keys.IMAGE_GLOBAL][i3:i3 + 1].clone()
    d = policy.config.action_dim
    with torch.no_grad():
        chunk = policy.predict_chunk(obs, torch.Generator().manual_seed(0))[..., :d]
    err3 = float(((chunk - batch[keys.ACTION][i3:i3 + 1, ..., :d]) ** 2).mean())
    err0 = float(((chunk - batch[keys.ACTION][i0:i0 + 1, ..., :d]) ** 2).mean())
    assert err3 < err0 / 5, (err3, err0)


def _window(root, cfg, object_state_offset: float = 0.0):
    """The policy's window at ``WINDOW_STEP`` of episode 0 of an ``image_only_store`` at ``root``, read through the
    DataModule (whose keys come from the policy), the store's object_state shifted by ``object_state_offset``."""
    store = image_only_store(root, object_state_offset)
    dm = WindowDataModule(str(store.root), batch_size=4, val_fraction=0.0)
    dm.use_policy(cfg)
    dm.setup("fit")
    return dm, dm.train_buffer.windows([WINDOW_STEP])


def test_image_changes_the_output_and_object_state_does_not(tmp_path):
    """Untrained: the encoder is wired into the conditioning (another image, another chunk for the same noise);
    object_state is no input: a store whose object_state differs by 100 gives bit-identical chunks, and so does
    an object_state handed to the policy beside its observations."""
    cfg = vision_config()
    dm, batch = _window(tmp_path / "a" / "drawer", cfg)
    _, shifted = _window(tmp_path / "b" / "drawer", cfg, object_state_offset=100.0)
    module = TeacherModule(cfg)
    module.fit_stats(dm.stats)
    policy = module.online.eval()

    def chunk(o):
        with torch.no_grad():
            return policy.predict_chunk(o, torch.Generator().manual_seed(1))

    obs = {k: batch[k] for k in cfg.obs_spec()}
    ref = chunk(obs)
    moved = dict(obs, **{keys.IMAGE_GLOBAL: patch_image(3).expand_as(obs[keys.IMAGE_GLOBAL]).clone()})
    assert (chunk(moved) - ref).abs().max() > 1e-3
    assert torch.equal(chunk({k: shifted[k] for k in cfg.obs_spec()}), ref)
    assert torch.equal(chunk(dict(obs, **{keys.OBJECT_STATE: torch.full((1, cfg.obs_horizon, 3), 100.0)})), ref)


def test_augmentation_is_on_in_training_and_off_at_evaluation(tmp_path):
    """The module's random crop: two training-mode crops of one window differ; in eval mode the crop is the
    centre, the same every call, and the module's predictions are deterministic given the noise."""
    cfg = vision_config()
    module = TeacherModule(cfg)
    img = torch.randint(0, 256, (1, cfg.obs_horizon, 3, SIDE, SIDE), dtype=torch.uint8,
                        generator=torch.Generator().manual_seed(0))
    enc = module.online.net.encoder
    module.train()
    assert enc.training and module.ema_policy.net.encoder.training is False   # the EMA copy is never trained
    crops = [enc.crop({keys.IMAGE_GLOBAL: img}, torch.Generator().manual_seed(s))[keys.IMAGE_GLOBAL] for s in (0, 1)]
    assert not torch.equal(crops[0], crops[1])
    module.eval()
    a, b = (enc.crop({keys.IMAGE_GLOBAL: img}, torch.Generator().manual_seed(s))[keys.IMAGE_GLOBAL] for s in (0, 1))
    assert torch.equal(a, b) and torch.equal(a, img[..., 2:30, 2:30])


def _policy_config(args: list[str]):
    """The policy config LightningCLI builds from ``args`` (its --print_config, nothing trained)."""
    import contextlib
    import io

    import yaml

    from admitdiff.models import PolicyConfig
    from admitdiff.training.cli import cli_main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
        cli_main(args + ["--print_config"])
    assert exc.value.code in (0, None)
    return PolicyConfig.from_dict(yaml.safe_load(out.getvalue())["model"]["init_args"]["policy"])


def test_visuomotor_presets_observe_no_simulator_only_key():
    """Every study preset in the vision setting trains each of its runs with an encoder of its own (students take
    their teacher's) on the task's cameras, the proprioception and (AdmitDiff only) the wrench: no object state,
    on all five tasks; the CPU presets with the CPU encoder, ``full`` with ResNet-18."""
    import dataclasses

    from admitdiff.models.config import PROPRIO_DIMS
    from admitdiff.pipeline import PRESETS, TRAININGS, train_overrides
    from admitdiff.sim.tasks.base import TaskConfig

    # the CPU presets share one encoder and observation set (study and long are the demo's with other budgets)
    assert all(PRESETS[n].vision_encoder == PRESETS["demo"].vision_encoder for n in ("study", "long"))
    cells = [("demo", task, run) for task in keys.TASKS for run, (_, teacher) in TRAININGS.items() if teacher is None]
    cells += [("full", task, "admitdiff_teacher") for task in ("drawer", "insertion")]
    for name, task, run in cells:
        preset = dataclasses.replace(PRESETS[name], low_dim=False)
        cams = tuple(TaskConfig.load(task).cameras)
        cfg = _policy_config(train_overrides(task, run, preset, "data/x", "runs/x", "runs"))
        spec = cfg.obs_spec()
        assert keys.OBJECT_STATE not in spec and cfg.object_state_dim == 0, (name, task, run)
        assert set(spec) == {*(keys.CAMERA_KEYS[c] for c in cams), *PROPRIO_DIMS,
                             *([keys.WRENCH] if run == "admitdiff_teacher" else [])}, (name, task, run, spec)
        if name == "full":
            assert cfg.encoder.widths == (64, 128, 256, 512) and cfg.encoder.blocks == (2, 2, 2, 2)
        else:
            assert cfg.encoder.widths == (16, 32, 64) and cfg.encoder.blocks == (1, 1, 1)
