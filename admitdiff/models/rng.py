"""The per-sample random draws of the training losses (EDM noise and noise levels, CTM times and noise, DDPM steps
and noise, random image crops), written once, so that a training step's randomness can be a function of the GLOBAL
batch, or of each batch row alone (the samplers' inference noise in the evaluation).

Every draw whose leading (or ``dim``-th) size is a per-sample count goes through :func:`randn`, :func:`rand` or
:func:`randint`, which take the ``generator`` argument the models pass around:

    None                   torch's global RNG (as ``torch.randn(..., generator=None)``)
    torch.Generator        that generator, the shape as asked
    GlobalBatchRNG         a generator that is IDENTICAL on every data-parallel rank, plus this rank's place in
                           the global batch: the draw is made for ``world_size`` x the per-rank count (the global
                           batch, rank 0's samples first) and this rank gets its slice
                           ``[rank * n, (rank + 1) * n)`` along ``dim``
    B torch.Generators     one per batch row (``dim`` 0): row b is ``fn(shape[1:])`` from generator b alone, so a
                           row's draw does not depend on the batch it is in. The evaluation gives every episode
                           its own stream (``evaluation.policy_module``): an episode then samples the same chunks
                           whether it runs alone, in a ``ParallelEnv`` batch or on a Ray worker

Why (docs/distributed.md): with DDP every rank holds B of the global batch's N x B windows (rank r: windows
``[r B, (r + 1) B)`` of the step's global draw, ``data.sampler.WindowSampler``). When every rank draws the whole
global batch's noise from the same stream and keeps its slice, sample i of the global batch sees the same
(window, noise, sigma, crop) on N ranks of batch B as in one process of batch N x B, so a DDP step equals the
single-process step up to the float reduction order of the gradient average. Drawing B per rank from a shared
stream would give every rank the SAME noise (correlated samples); drawing from per-rank streams would make the
result depend on the world size. Drawing N x B per rank costs N x the random numbers, negligible beside the
network. Draws are consumed in a fixed order per loss, so the slicing stays aligned draw by draw.

Shapes: ``shape[dim]`` is the per-rank count (B, or B x To for the flattened images of a crop). The global draw
is ordered sample-major, so a per-rank count of B x To flattened from (B, To) slices whole samples.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Callable, Sequence, Union

import torch
from torch import Tensor

__all__ = ["GlobalBatchRNG", "Generator", "mix_seed", "randn", "rand", "randint"]


def mix_seed(*parts: int) -> int:
    """A 63-bit seed mixed from integer ``parts`` (a hash, blake2b): nearby inputs give unrelated streams, the same
    inputs the same stream in every process. The one place seeds are derived from other seeds: a training step's
    (run seed, optimizer step, micro-batch: ``PolicyModule.step_generator``), an evaluation episode's sampler
    noise (evaluation seed, world seed: ``ChunkPolicy``)."""
    digest = hashlib.blake2b(",".join(str(int(p)) for p in parts).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") % 2 ** 63


@dataclass(frozen=True)
class GlobalBatchRNG:
    """A generator shared by every data-parallel rank and this rank's slice of the global batch (see the module
    docstring). ``generator`` must hold the same state on every rank (seeded from the run's seed and the step,
    ``mix_seed``)."""

    generator: torch.Generator
    rank: int = 0
    world_size: int = 1

    def __post_init__(self) -> None:
        if self.world_size < 1 or not 0 <= self.rank < self.world_size:
            raise ValueError(f"GlobalBatchRNG: need 0 <= rank < world_size, got rank {self.rank}, "
                             f"world_size {self.world_size}")


Generator = Union[torch.Generator, GlobalBatchRNG, Sequence[torch.Generator], None]


def _draw(fn: Callable[..., Tensor], shape: Sequence[int], generator: Generator, dim: int, device) -> Tensor:
    """``fn(shape, generator=g, device=...)`` drawn on the GENERATOR's device (``device`` without one) and moved to
    ``device`` once: the evaluation's per-episode CPU generators give the same noise whether the policy runs on the
    CPU or a GPU. For a :class:`GlobalBatchRNG`, ``fn`` of the global shape (``shape[dim]`` x world_size) narrowed
    to this rank's ``shape[dim]`` entries: the one place the global batch is sliced."""
    shape = tuple(int(s) for s in shape)

    def draw(s: tuple[int, ...], g: torch.Generator | None) -> Tensor:
        return fn(s, generator=g, device=g.device if g is not None else device)

    if isinstance(generator, (list, tuple)):
        if dim != 0 or len(generator) != shape[0]:
            raise ValueError(f"{len(generator)} per-row generators for shape {shape} (rows along dim {dim})")
        x = torch.stack([draw(shape[1:], g) for g in generator])
    elif not isinstance(generator, GlobalBatchRNG):
        x = draw(shape, generator)
    else:
        n = shape[dim]
        full = shape[:dim] + (n * generator.world_size,) + shape[dim + 1:]
        x = draw(full, generator.generator).narrow(dim, generator.rank * n, n)
    return x if device is None else x.to(device)


def randn(shape: Sequence[int], generator: Generator = None, *, dim: int = 0, device=None,
          dtype: torch.dtype | None = None) -> Tensor:
    """Standard normal draws of ``shape`` (``shape[dim]`` per-sample, see :func:`_draw`)."""
    return _draw(lambda s, **kw: torch.randn(s, dtype=dtype, **kw), shape, generator, dim, device)


def rand(shape: Sequence[int], generator: Generator = None, *, dim: int = 0, device=None) -> Tensor:
    """Uniform [0, 1) draws of ``shape`` (``shape[dim]`` per-sample)."""
    return _draw(lambda s, **kw: torch.rand(s, **kw), shape, generator, dim, device)


def randint(low: int, high: int, shape: Sequence[int], generator: Generator = None, *, dim: int = 0,
            device=None) -> Tensor:
    """Integers uniform in [low, high) of ``shape`` (``shape[dim]`` per-sample), int64."""
    return _draw(lambda s, **kw: torch.randint(low, high, s, **kw), shape, generator, dim, device)
