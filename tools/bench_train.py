"""Training throughput as JSON: the data path before / after the TorchRL replay buffer, and the three losses.

    python tools/bench_train.py [--sections data,model,encoders] [--batch-size 64] [--data-batches 40] [--rounds 5]
                                [--num-workers 0] [--model-batch-size 16] [--steps 5] [--threads 1]

``data``: windows/s of the DataModule's training loader on one synthetic store (``data.synthetic``, 40 episodes of
150 steps; ``vision`` adds two 3x96x96 uint8 cameras), per mode: ``before`` is the WindowDataset path of commit
71a8079 (a copy below: the episodes concatenated in RAM, torch's RandomSampler + BatchSampler, one vectorized
gather per batch), ``after`` the replay buffer of ``WindowDataModule`` (``LazyTensorStorage``), ``after_memmap``
the same buffer on a ``LazyMemmapStorage``; the same store, batch size, workers and obs keys, the paths
interleaved ``--rounds`` times (median reported, ``ratio`` = after / before, measured in this run). ``fit`` adds one
optimizer step of the tests' CPU-sized teacher (``training.diagnostics.tiny_policy_config``) to every batch
(low-dim only): the samples/s a training run sees. ``model``: one optimizer step = the policy's loss (EDM teacher L_DSM, CTM
student L_cons with a frozen teacher and target network, DDPM) + backward + AdamW, paper-size networks on
synthetic windows, no Lightning and no data loading. Prints {"data": {mode: {...}}, "results": {mode: {method:
{"windows_per_s", "step_ms_p50"}}}}. ``encoders``: the image-encoder candidates (``ENCODER_CANDIDATES``: ResNet-18 and
narrower ResNets, 96 or 64 px images), each with the drawer's camera and with both: forward and teacher training
step in ms per sample (the demo preset's U-Net), the numbers the CPU vision preset was chosen by.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDict
from torch.utils.data import BatchSampler, DataLoader, Dataset, RandomSampler

from admitdiff import keys
from admitdiff.data import EpisodeStore, window_buffer
from admitdiff.data.synthetic import make_store
from admitdiff.models import AdmitDiffPolicy, PolicyConfig
from admitdiff.models.normalizer import unit_stats
from admitdiff.training.datamodule import WindowDataModule
from admitdiff.training.diagnostics import tiny_policy_config
from admitdiff.training.modules import OptimConfig, TeacherModule

VISION_KEYS = [keys.IMAGE_GLOBAL, keys.IMAGE_PALM]


# ---- the data path before the replay buffer (admitdiff/data/sampler.py and training/datamodule.py at 71a8079) ----
class WindowDataset(Dataset):
    """The replaced WindowDataset's data path: selected episodes concatenated, an index table of (episode id,
    first buffer row, length, window start step), one vectorized gather per batch (its checks left out)."""

    def __init__(self, store: EpisodeStore, obs_keys: Sequence[str], episodes: Sequence[int], *, obs_horizon: int,
                 pred_horizon: int, action_horizon: int, action_key: str = keys.ACTION):
        self.obs_keys, self.action_key, self.obs_horizon = tuple(obs_keys), action_key, obs_horizon
        parts, rows, offset = [], [], 0
        for index in episodes:
            td = store.episode(index).select(*obs_keys, action_key)
            n_steps = td.batch_size[0]
            for start in range(-(obs_horizon - 1), n_steps - pred_horizon + action_horizon):
                rows.append((index, offset, n_steps, start))
            parts.append(td)
            offset += n_steps
        self._buffer = torch.cat(parts)
        self._index = torch.tensor(rows, dtype=torch.int64)
        self._offsets = torch.arange(pred_horizon, dtype=torch.int64)

    def __len__(self) -> int:
        return self._index.shape[0]

    def get_batch(self, items: Sequence[int]) -> TensorDict:
        items = torch.as_tensor(items, dtype=torch.int64).reshape(-1)
        if items.numel() and (items.min() < -len(self) or items.max() >= len(self)):
            raise IndexError(f"window index out of range [0, {len(self)}): {items.tolist()}")
        items = items % len(self)
        rows = self._index[items]
        raw = rows[:, 3:4] + self._offsets
        length = rows[:, 2:3]
        steps = raw.clamp(min=0).minimum(length - 1)
        real = (raw >= 0) & (raw < length)
        buffer_rows = rows[:, 1:2] + steps
        obs_rows = buffer_rows[:, : self.obs_horizon]
        out = {key: self._buffer.get(key)[obs_rows] for key in self.obs_keys}
        out[self.action_key] = self._buffer.get(self.action_key)[buffer_rows]
        out[keys.PAD_MASK] = real
        out[keys.EPISODE] = rows[:, 0]
        out[keys.STEP] = steps
        return TensorDict(out, batch_size=[items.shape[0]])


class _BatchView(Dataset):
    def __init__(self, windows: WindowDataset) -> None:
        self.windows = windows

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, items):
        return self.windows.get_batch(list(items))


def _already_batched(batch):
    return batch


def before_loader(dm: WindowDataModule, store: EpisodeStore) -> DataLoader:
    """The training loader of 71a8079's DataModule over ``dm``'s training episodes and windows."""
    windows = WindowDataset(store, dm.obs_keys, dm.train_episodes, obs_horizon=dm.obs_horizon,
                            pred_horizon=dm.pred_horizon, action_horizon=dm.action_horizon)
    batches = BatchSampler(RandomSampler(range(len(windows))), dm.batch_size, drop_last=False)
    return DataLoader(_BatchView(windows), batch_size=None, sampler=batches, collate_fn=_already_batched,
                      num_workers=dm.num_workers, persistent_workers=dm.num_workers > 0)


# ---- measurements ---------------------------------------------------------------------------------------------------
def _rate(loader: DataLoader, n_batches: int, step=None) -> float:
    """Windows/s of ``n_batches`` batches of ``loader`` (after one warm-up batch), each through ``step`` if given."""
    it = itertools.chain.from_iterable(iter(loader) for _ in itertools.count())   # epoch after epoch
    first = next(it)
    if step is not None:
        step(first)
    n, t0 = 0, time.perf_counter()
    for batch in itertools.islice(it, n_batches):
        if step is not None:
            step(batch)
        n += batch.batch_size[0]
    return n / (time.perf_counter() - t0)


def _teacher_step(cfg: PolicyConfig, stats):
    module = TeacherModule(cfg, optim=OptimConfig(warmup_steps=1))
    module.fit_stats(stats)
    policy = module.online.train()
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)

    def step(batch):
        loss = policy.compute_loss(batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def data_results(args) -> dict:
    """Windows/s before / after per mode (module docstring), the paths interleaved ``args.rounds`` times."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        for mode in ("lowdim", "vision"):
            store = make_store(Path(tmp) / mode, n_episodes=args.episodes, n_steps=args.episode_steps,
                               image_hw=(96, 96) if mode == "vision" else None)
            cfg = tiny_policy_config(sampler="teacher", cameras=("global", "palm") if mode == "vision" else ())
            dm = WindowDataModule(str(store.root), batch_size=args.batch_size, num_workers=args.num_workers)
            dm.use_policy(cfg)
            dm.setup("fit")
            torch.manual_seed(0)
            memmap = window_buffer(store, dm.obs_keys, obs_horizon=dm.obs_horizon, pred_horizon=dm.pred_horizon,
                                   action_horizon=dm.action_horizon, batch_size=dm.batch_size,
                                   episodes=dm.train_episodes, scratch_dir=Path(tmp) / f"{mode}_rb")
            ram = dm.train_buffer
            loaders = {"before": before_loader(dm, store), "after": dm.train_dataloader()}
            dm.train_buffer = memmap
            loaders["after_memmap"] = dm.train_dataloader()
            dm.train_buffer = ram
            # fit: the low-dim teacher only (a vision step on a CPU takes seconds and hides the data path)
            measures = {"loader": (args.data_batches, None)}
            if mode == "lowdim":
                measures["fit"] = (args.fit_batches, _teacher_step(cfg, dm.stats))
            rates = {(name, what): [] for name in loaders for what in measures}
            for _ in range(args.rounds):
                for name, loader in loaders.items():
                    for what, (n_batches, step) in measures.items():
                        rates[name, what].append(_rate(loader, n_batches, step))
            med = {k: statistics.median(v) for k, v in rates.items()}
            out[mode] = {"obs_keys": dm.obs_keys, "windows": ram.num_windows, "steps": len(ram)}
            for what in measures:
                out[mode][what] = {**{name: round(med[name, what], 1) for name in loaders},
                                   "ratio": round(med["after", what] / med["before", what], 3),
                                   "ratio_memmap": round(med["after_memmap", what] / med["before", what], 3)}
    return {"batch_size": args.batch_size, "num_workers": args.num_workers, "rounds": args.rounds,
            "batches_per_round": {"loader": args.data_batches, "fit": args.fit_batches},
            "store": {"episodes": args.episodes, "episode_steps": args.episode_steps}, "windows_per_s": out}


def _batch(cfg: PolicyConfig, b: int, device: torch.device) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    out = {k: (torch.randint(0, 256, (b, cfg.obs_horizon, *s), generator=g, dtype=torch.uint8) if len(s) == 3
               else torch.rand(b, cfg.obs_horizon, *s, generator=g)) for k, s in cfg.obs_spec().items()}
    out[keys.ACTION] = torch.rand(b, cfg.pred_horizon, keys.ACTION_DIM, generator=g) * 2 - 1
    out[keys.PAD_MASK] = torch.ones(b, cfg.pred_horizon, dtype=torch.bool)
    return {k: v.to(device) for k, v in out.items()}


def _loss_fn(name: str, cfg: PolicyConfig, device: torch.device):
    policy = AdmitDiffPolicy(cfg).to(device)
    policy.set_stats(unit_stats(cfg.normalized_dims(), cfg.image_channels()))
    if name == "student":
        teacher = policy.eval().requires_grad_(False)
        policy = AdmitDiffPolicy.student_from_teacher(teacher)
        target = AdmitDiffPolicy.student_from_teacher(teacher).eval().requires_grad_(False)
        return policy, lambda batch: policy.distillation_loss(batch, teacher, target)["loss"]
    return policy, lambda batch: policy.compute_loss(batch)["loss"]


def model_results(args, device: torch.device) -> dict:
    modes = {"lowdim": dict(cameras=(), object_state_dim=7), "vision": dict(cameras=("global", "palm"))}
    results: dict[str, dict] = {}
    for mode in args.modes.split(","):
        results[mode] = {}
        for name in ("teacher", "student", "dp"):
            kw = dict(method="dp") if name == "dp" else dict(method="admitdiff", sampler="teacher")
            cfg = PolicyConfig(**modes[mode], **kw)
            policy, loss_fn = _loss_fn(name, cfg, device)
            policy.train()
            opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
            batch = _batch(cfg, args.model_batch_size, device)
            times = []
            for i in range(args.steps + 1):
                t0 = time.perf_counter()
                loss = loss_fn(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if device.type == "cuda":
                    torch.cuda.synchronize()
                if i > 0:                      # the first step pays allocator / kernel warm-up
                    times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            results[mode][name] = {"windows_per_s": round(args.model_batch_size / med, 2),
                                   "step_ms_p50": round(med * 1e3, 1)}
    return results


# ---- image encoder candidates (issue 19): the paper's ResNet-18 and narrower ones of the same family --------
ENCODER_CANDIDATES = {
    "resnet18_84": dict(widths=(64, 128, 256, 512), blocks=(2, 2, 2, 2), image_shape=(3, 96, 96), crop_shape=(84, 84)),
    "resnet18_half_84": dict(widths=(32, 64, 128, 256), blocks=(2, 2, 2, 2), image_shape=(3, 96, 96),
                             crop_shape=(84, 84)),
    "resnet10_w32_84": dict(widths=(32, 64, 128, 256), blocks=(1, 1, 1, 1), image_shape=(3, 96, 96),
                            crop_shape=(84, 84)),
    "resnet10_w16_84": dict(widths=(16, 32, 64, 128), blocks=(1, 1, 1, 1), image_shape=(3, 96, 96),
                            crop_shape=(84, 84)),
    "resnet8_w16_84": dict(widths=(16, 32, 64), blocks=(1, 1, 1), image_shape=(3, 96, 96), crop_shape=(84, 84)),
    "resnet10_w16_56": dict(widths=(16, 32, 64, 128), blocks=(1, 1, 1, 1), image_shape=(3, 64, 64),
                            crop_shape=(56, 56)),
    "resnet8_w16_56": dict(widths=(16, 32, 64), blocks=(1, 1, 1), image_shape=(3, 64, 64), crop_shape=(56, 56)),
}


def encoder_results(args, device: torch.device) -> dict:
    """Per candidate and camera set: the observation encoder's forward (eval, no grad) and one teacher training
    step (loss + backward + AdamW; the demo preset's U-Net) in ms per sample, at ``--model-batch-size``."""
    from admitdiff.models import EncoderConfig, UNetConfig
    from admitdiff.pipeline import PRESETS

    demo = PRESETS["demo"]
    out: dict[str, dict] = {}
    for name, enc in ENCODER_CANDIDATES.items():
        for cams in (("global",), ("global", "palm")):
            cfg = PolicyConfig(method="admitdiff", sampler="teacher", cameras=cams,
                               encoder=EncoderConfig(**enc, lowdim_hidden_dim=demo.lowdim_hidden_dim,
                                                     lowdim_feature_dim=demo.lowdim_feature_dim),
                               unet=UNetConfig(down_dims=demo.unet_down_dims))
            policy, loss_fn = _loss_fn("teacher", cfg, device)
            batch = _batch(cfg, args.model_batch_size, device)
            encoder = policy.net.encoder
            obs = {k: batch[k] for k in cfg.obs_spec()}

            def forward():
                with torch.no_grad():
                    encoder(policy.prepare_obs(obs))

            opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)

            def step():
                loss = loss_fn(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()

            row = {"image_params": sum(p.numel() for p in encoder.images.parameters())}
            for label, fn, train in (("forward", forward, False), ("train_step", step, True)):
                policy.train(train)
                times = []
                for i in range(args.steps + 1):
                    t0 = time.perf_counter()
                    fn()
                    if device.type == "cuda":
                        torch.cuda.synchronize()
                    if i > 0:
                        times.append(time.perf_counter() - t0)
                row[f"{label}_ms_per_sample"] = round(statistics.median(times) * 1e3 / args.model_batch_size, 3)
            out[f"{name}/{'+'.join(cams)}"] = {**row, **{k: list(v) for k, v in enc.items()}}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sections", default="data,model", help="data, model or both")
    ap.add_argument("--batch-size", type=int, default=64, help="data: windows per batch")
    ap.add_argument("--num-workers", type=int, default=0, help="data: DataLoader workers")
    ap.add_argument("--episodes", type=int, default=40, help="data: synthetic episodes")
    ap.add_argument("--episode-steps", type=int, default=150, help="data: steps per episode")
    ap.add_argument("--data-batches", type=int, default=40, help="data: batches per loader measurement")
    ap.add_argument("--fit-batches", type=int, default=5, help="data: batches per loader + step measurement")
    ap.add_argument("--rounds", type=int, default=5, help="data: interleaved measurements per path")
    ap.add_argument("--model-batch-size", type=int, default=16)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--modes", default="lowdim,vision")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    if not sections or sections - {"data", "model", "encoders"}:
        ap.error(f"--sections takes data, model and/or encoders, got {args.sections!r}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    report = {"device": str(device), "threads": args.threads}
    if "data" in sections:
        report["data"] = data_results(args)
    if "model" in sections:
        report.update(batch_size=args.model_batch_size, steps=args.steps, results=model_results(args, device))
    if "encoders" in sections:
        report.update(batch_size=args.model_batch_size, steps=args.steps, encoders=encoder_results(args, device))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
