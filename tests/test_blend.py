"""ChunkPolicy's cross-fade of overlapping chunks (issue 23): chunks whose overlaps disagree by a known offset
d hand over in one step of d with blending off and in steps of d / (n + 1) with n blended points."""

from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

from admitdiff import keys
from admitdiff.envs.transforms import CHUNK_VALID
from admitdiff.evaluation.policy_module import ChunkPolicy

TO, TA, TP = 2, 4, 8           # overlap Tp - To + 1 - Ta = 3
V = 1e-3                       # m per 0.1 s step along x: the motion every chunk agrees on
D = 5e-3                       # m along y: each new chunk is offset from the previous one's prediction


class OffsetPolicy(torch.nn.Module):
    """Chunk c (the c-th call) predicts, for the step t0 + i - (To - 1) of its index i, x = V * step and
    y = D * c: every chunk continues the motion exactly but sits D further along y than the last."""

    def __init__(self):
        super().__init__()
        self.config = SimpleNamespace(obs_horizon=TO, action_horizon=TA, pred_horizon=TP, obs_spec=lambda: {
            keys.EE_POS: (3,)})
        self.calls = 0
        self.device = torch.device("cpu")

    def predict_chunk(self, window, generator=None, num_steps=None):
        b = window[keys.EE_POS].shape[0]
        t0 = self.calls * TA
        steps = t0 + torch.arange(TP, dtype=torch.float64) - (TO - 1)
        chunk = torch.zeros(b, TP, keys.ACTION_DIM, dtype=torch.float64)
        chunk[..., 0] = V * steps
        chunk[..., 1] = D * self.calls
        self.calls += 1
        return chunk

    def executed_points(self, chunk):
        return chunk[:, TO - 1:TO - 1 + TA]


def _run(blend: int, chunks: int = 3) -> torch.Tensor:
    module = ChunkPolicy(policy=OffsetPolicy(), blend_points=blend)
    points = []
    for c in range(chunks):
        td = TensorDict({keys.EE_POS: torch.zeros(TA, 3), CHUNK_VALID: torch.full((TA,), c > 0)}, batch_size=())
        points.append(module(td)["action"])
    return torch.cat(points)                                   # (chunks * Ta, 28)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_blending_bounds_the_handover_step_to_d_over_n_plus_one(n):
    off, on = _run(0), _run(n)
    dy_off, dy_on = off[1:, 1].diff(prepend=off[:1, 1]), on[1:, 1].diff(prepend=on[:1, 1])
    j = torch.arange(1, len(off))
    # off: the full offset at every hand-over, nothing inside a chunk
    assert torch.allclose(dy_off[j % TA == 0], torch.tensor(D, dtype=torch.float64))
    assert torch.allclose(dy_off[j % TA != 0], torch.tensor(0.0, dtype=torch.float64))
    # on: the offset spread over the hand-over and the n points after it, D / (n + 1) each
    assert float(dy_on.abs().max()) == pytest.approx(D / (n + 1))
    for c in (1, 2):
        fade = dy_on[c * TA - 1:c * TA - 1 + n + 1]
        assert torch.allclose(fade, torch.full_like(fade, D / (n + 1)))
        assert float(on[c * TA + n, 1]) == pytest.approx(D * c)   # then exactly the new chunk
    # the motion the chunks agree on is untouched
    assert torch.allclose(on[:, 0], off[:, 0])


def test_a_reset_episode_starts_unblended_and_bad_counts_are_refused():
    module = ChunkPolicy(policy=OffsetPolicy(), blend_points=2)
    td = lambda valid: TensorDict({keys.EE_POS: torch.zeros(TA, 3), CHUNK_VALID: torch.full((TA,), valid)}, [])  # noqa: E731
    module(td(False))
    second = module(td(False))["action"]                       # chunk_valid all False: a fresh episode
    assert torch.allclose(second[:, 1], torch.tensor(D, dtype=torch.float64))
    with pytest.raises(ValueError, match="blend_points"):
        ChunkPolicy(policy=OffsetPolicy(), blend_points=4)     # more than the 3-point overlap


def _run_ensemble(m: float, chunks: int = 3, fresh_at: int | None = None) -> torch.Tensor:
    module = ChunkPolicy(policy=OffsetPolicy(), ensemble=m)
    points = []
    for c in range(chunks):
        valid = c > 0 and c != fresh_at
        td = TensorDict({keys.EE_POS: torch.zeros(2, TA, 3), CHUNK_VALID: torch.full((2, TA), valid)}, batch_size=[2])
        points.append(module(td)["action"])
    return torch.cat(points, dim=1)                            # (2, chunks * Ta, 28)


@pytest.mark.parametrize("m", [0.0, 0.01, 1.0])
def test_temporal_ensemble_is_acts_weighted_mean_over_the_chunks_covering_each_step(m):
    """Chunk c (issued at step Ta c) covers its H = Tp - To + 1 = 7 steps; its y is D c. Step t = Ta c + j is
    covered by chunk c and, for j < H - Ta = 3, by chunk c - 1 too (the older one, weight 1; the newer e^-m)."""
    out = _run_ensemble(m)
    y, x = out[0, :, 1], out[0, :, 0]
    w_new = torch.exp(torch.tensor(-m, dtype=torch.float64))
    for t in range(3 * TA):
        c, j = divmod(t, TA)
        want = D * c if c == 0 or j >= TP - TO + 1 - TA else D * ((c - 1) + c * w_new) / (1 + w_new)
        assert float(y[t]) == pytest.approx(float(want), abs=1e-15), (t, m)
    # what every chunk agrees on is executed exactly; both batch rows alike
    assert torch.allclose(x, V * torch.arange(3 * TA, dtype=torch.float64))
    assert torch.equal(out[0], out[1])


def test_temporal_ensemble_forgets_a_reset_episode_and_refuses_bad_settings():
    out = _run_ensemble(0.0, chunks=3, fresh_at=2)
    # chunk 2 starts a new episode: its steps are its own prediction alone (D * 2), not averaged with chunk 1
    assert torch.allclose(out[0, 2 * TA:, 1], torch.tensor(2 * D, dtype=torch.float64))
    assert float(out[0, TA, 1]) == pytest.approx(D / 2)      # chunk 1 was averaged with chunk 0
    with pytest.raises(ValueError, match="ensemble"):
        ChunkPolicy(policy=OffsetPolicy(), ensemble=-1.0)
    with pytest.raises(ValueError, match="ensemble"):
        ChunkPolicy(policy=OffsetPolicy(), ensemble=0.01, blend_points=1)


class AlternatingFingers(OffsetPolicy):
    """Every finger target alternates +W, -W from step to step (the 5 Hz Nyquist wobble at 10 Hz); x as above."""

    def predict_chunk(self, window, generator=None, num_steps=None):
        chunk = super().predict_chunk(window, generator, num_steps)
        steps = (self.calls - 1) * TA + torch.arange(TP) - (TO - 1)
        chunk[..., keys.ACTION_FINGERS] = W * (1.0 - 2.0 * (steps % 2)).to(torch.float64)[None, :, None]
        return chunk


W = 0.05   # rad


def test_finger_lowpass_damps_a_wobble_to_the_first_order_closed_form():
    """y_k = y_{k-1} + a (x_k - y_{k-1}) with x_k = W (-1)^k, a = dt / (dt + 1 / (2 pi f)), from y_0 = x_0 = +W:
    y_k = A (-1)^k + (W - A) (1 - a)^k with A = a W / (2 - a) (the particular solution plus the decaying
    homogeneous one); at f = 1 Hz, dt = 0.1 s: a = 0.38587, steady amplitude A = 0.01195 rad, a quarter of W."""
    a = 0.1 / (0.1 + 1.0 / (2.0 * torch.pi))
    amp = a * W / (2.0 - a)
    module = ChunkPolicy(policy=AlternatingFingers(), finger_cutoff_hz=1.0)
    out = []
    for c in range(5):
        td = TensorDict({keys.EE_POS: torch.zeros(TA, 3), CHUNK_VALID: torch.full((TA,), c > 0)}, batch_size=())
        out.append(module(td)["action"])
    out = torch.cat(out)                                       # (20, 28)
    k = torch.arange(len(out), dtype=torch.float64)
    want = amp * (-1.0) ** k + (W - amp) * (1.0 - a) ** k
    assert torch.allclose(out[:, keys.ACTION_FINGERS], want[:, None].expand(-1, keys.FINGER_DIM), atol=1e-12)
    assert abs(float(out[-1, 9])) == pytest.approx(0.011952, abs=1e-5)
    assert torch.allclose(out[:, 0], V * k)                    # the pose channels pass untouched
    # a fresh episode starts from its own first point, not from the last one's filter state
    td = TensorDict({keys.EE_POS: torch.zeros(TA, 3), CHUNK_VALID: torch.zeros(TA, dtype=torch.bool)}, [])
    first = module(td)["action"][0, keys.ACTION_FINGERS]
    assert torch.allclose(first, torch.full((keys.FINGER_DIM,), W, dtype=torch.float64))   # step 20: +W
    with pytest.raises(ValueError, match="cutoff_hz"):
        ChunkPolicy(policy=AlternatingFingers(), finger_cutoff_hz=0.0)


class NoisyPolicy(OffsetPolicy):
    """Every chunk point is MU + SIG n, n ~ N(0, 1) from the given generator(s) (``models.rng``): one
    observation's chunks spread by SIG, their mean MU."""

    def predict_chunk(self, window, generator=None, num_steps=None, samples=1):
        from admitdiff.models import rng

        b = window[keys.EE_POS].shape[0] * samples
        self.rows_seen = b
        return MU + SIG * rng.randn((b, TP, keys.ACTION_DIM), generator, device="cpu", dtype=torch.float64)


MU, SIG = 0.3, 0.01


@pytest.mark.parametrize("k", [1, 4, 16])
def test_mean_of_k_samples_shrinks_the_spread_by_sqrt_k(k):
    """The executed points' std over 2000 independent rows is SIG / sqrt(K) (the mean of K i.i.d. draws), their
    mean MU; the policy sees the batch K times over in one call. Tolerance: the std estimate of 2000 x 4 x 28
    normal values is within about 1 % (2 x 1 / sqrt(2 n))."""
    policy = NoisyPolicy()
    module = ChunkPolicy(policy=policy, samples_per_chunk=k)
    td = TensorDict({keys.EE_POS: torch.zeros(2000, TA, 3), CHUNK_VALID: torch.zeros(2000, TA, dtype=torch.bool)},
                    batch_size=[2000])
    out = module(td)["action"]                                 # (2000, Ta, 28)
    assert policy.rows_seen == 2000 * k
    assert float(out.std()) == pytest.approx(SIG / k ** 0.5, rel=0.02)
    assert float(out.mean()) == pytest.approx(MU, abs=4 * SIG / (k * out.numel()) ** 0.5)


def test_mean_of_samples_keeps_each_episode_its_own_stream_and_refuses_warm_start():
    """With per-episode generators (an ``episode_seed`` in the input), an episode's mean chunk is the same alone
    or beside another episode (its K draws come from its own stream), and differs between world seeds."""
    from admitdiff.envs.base import EPISODE_SEED

    def run(seeds):
        module = ChunkPolicy(policy=NoisyPolicy(), samples_per_chunk=4, seed=3)
        n = len(seeds)
        td = TensorDict({keys.EE_POS: torch.zeros(n, TA, 3), CHUNK_VALID: torch.zeros(n, TA, dtype=torch.bool),
                         EPISODE_SEED: torch.tensor(seeds)[:, None, None].expand(n, TA, 1)}, batch_size=[n])
        return module(td)["action"]

    alone, pair = run([11]), run([7, 11])
    assert torch.equal(alone[0], pair[1]) and not torch.allclose(pair[0], pair[1])
    with pytest.raises(ValueError, match="samples_per_chunk"):
        ChunkPolicy(policy=NoisyPolicy(), samples_per_chunk=2, warm_start=0.5)
    with pytest.raises(ValueError, match="samples_per_chunk"):
        ChunkPolicy(policy=NoisyPolicy(), samples_per_chunk=0)


def test_tapered_ensemble_fades_each_chunk_in_and_out_by_the_hann_closed_form():
    """H = 7 points per prediction, Ta = 4: step 4c + j (c >= 1, j < 3) is covered by chunk c at its index j and
    chunk c - 1 at index 4 + j, weights sin^2(pi (i + 1) / 8): j = 0: 0.1464 and 0.8536, j = 1: 0.5 and 0.5,
    j = 2: 0.8536 and 0.1464 (m = 0). So y = D (c - 0.8536), D (c - 0.5), D (c - 0.1464), D c: steps of 0.146,
    0.354, 0.354, 0.146 D where ACT's plain mean steps 0.5 D at the hand-over and 0.5 D after the overlap."""
    module = ChunkPolicy(policy=OffsetPolicy(), ensemble=0.0, ensemble_taper=True)
    pts = []
    for c in range(3):
        td = TensorDict({keys.EE_POS: torch.zeros(TA, 3), CHUNK_VALID: torch.full((TA,), c > 0)}, batch_size=())
        pts.append(module(td)["action"])
    y = torch.cat(pts)[:, 1] / D
    s1, s3 = 0.14644660940672624, 0.8535533905932737       # sin^2(pi/8), sin^2(3 pi/8)
    for c in (1, 2):
        want = torch.tensor([c - s3, c - 0.5, c - s1, c], dtype=torch.float64)
        assert torch.allclose(y[4 * c:4 * c + 4], want, atol=1e-12)
    assert torch.allclose(y[:4], torch.zeros(4, dtype=torch.float64))          # chunk 0 alone
    plain = _run_ensemble(0.0)[0, :, 1] / D
    assert float(y.diff().abs().max()) == pytest.approx(0.5 - s1)            # 0.354 against ACT's 0.5
    assert float(plain.diff().abs().max()) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="ensemble_taper needs ensemble"):
        ChunkPolicy(policy=OffsetPolicy(), ensemble_taper=True)


def test_pos_offset_shifts_every_executed_p_d_and_nothing_else():
    """``pos_offset_m`` adds the same world-frame vector to the position of every executed point, after the
    ensembling (whose kept predictions stay unshifted: chunk c executes x = V * step, y = D * c or the ensemble's
    mean of it, plus the offset exactly); rotation, fingers and force are as without it."""
    offset = (1e-3, -2e-3, -4e-3)                              # m, world
    plain = _run_ensemble(0.0, chunks=3)
    module = ChunkPolicy(policy=OffsetPolicy(), ensemble=0.0, pos_offset_m=offset)
    shifted = []
    for c in range(3):
        td = TensorDict({keys.EE_POS: torch.zeros(2, TA, 3), CHUNK_VALID: torch.full((2, TA), c > 0)}, [2])
        shifted.append(module(td)["action"])
    shifted = torch.cat(shifted, dim=1)                        # (2, 3 Ta, 28)
    want = plain.clone()
    want[..., 0] += 1e-3
    want[..., 1] -= 2e-3
    want[..., 2] -= 4e-3
    assert torch.allclose(shifted, want, rtol=0, atol=1e-15)
    assert torch.equal(shifted[..., 3:], plain[..., 3:])
    assert torch.allclose(shifted[..., 2], torch.tensor(-4e-3, dtype=torch.float64))   # every chunk's z is 0
    for bad in ((0.0, 0.0), (0.0, float("nan"), 0.0)):
        with pytest.raises(ValueError, match="pos_offset_m"):
            ChunkPolicy(policy=OffsetPolicy(), pos_offset_m=bad)


@pytest.mark.parametrize("sampler", ["teacher", "student"])
@pytest.mark.parametrize("camera", [False, True])
def test_k_samples_encode_each_observation_once_and_equal_k_repeated_rows(sampler, camera):
    """``predict_chunk(window, samples=K)`` encodes each observation once and samples K chunks from it: the chunks
    of the window with each row repeated K times (each encoded anew), row b's K draws from its own generator;
    the encoder runs on B windows, not B K. Low-dimensional: bit for bit; with a camera the convolutions of a
    batch of B and of B K round differently in float32 (here up to ~1e-5 m), so to 1e-4."""
    import dataclasses

    from admitdiff.models.config import EncoderConfig
    from admitdiff.models.policy import AdmitDiffPolicy
    from tests.policy_helpers import tiny_drawer_policy, tiny_drawer_stats

    cfg = tiny_drawer_policy(ta=4, sampler=sampler).config
    if camera:
        cfg = dataclasses.replace(cfg, cameras=("global",), object_state_dim=0, encoder=EncoderConfig(
            widths=(8, 16), blocks=(1, 1), num_keypoints=8, image_feature_dim=16, lowdim_hidden_dim=16,
            lowdim_feature_dim=8))
    with torch.random.fork_rng():
        torch.manual_seed(0)
        policy = AdmitDiffPolicy(cfg).eval()
    stats = tiny_drawer_stats(cfg)
    for cam in cfg.camera_keys:
        stats[f"{cam}.mean"], stats[f"{cam}.std"] = torch.full((3,), 0.5), torch.full((3,), 0.25)
    policy.set_stats(stats)
    b, k, to = 3, 4, cfg.obs_horizon
    g = torch.Generator().manual_seed(5)
    window = {key: torch.randn(b, to, dims[0], generator=g, dtype=torch.float64)
              for key, dims in cfg.obs_spec().items() if key not in cfg.camera_keys}
    for cam in cfg.camera_keys:
        window[cam] = torch.randint(0, 256, (b, to, *cfg.encoder.image_shape), generator=g, dtype=torch.uint8)

    def gens():   # as ChunkPolicy passes them: each row's own generator, K times over
        return [g for g in (torch.Generator().manual_seed(s) for s in (11, 13, 15)) for _ in range(k)]

    seen = []
    hook = policy.net.encoder.register_forward_hook(lambda m, i, o: seen.append(o.shape[0]))
    once = policy.predict_chunk(window, gens(), samples=k)                      # (B K, Tp, 28)
    repeated = policy.predict_chunk({key: v.repeat_interleave(k, dim=0) for key, v in window.items()}, gens())
    hook.remove()
    assert seen == [b, b * k] and once.shape == (b * k, cfg.pred_horizon, keys.ACTION_DIM)
    assert torch.allclose(once, repeated, rtol=0, atol=1e-4) if camera else torch.equal(once, repeated)
    assert not torch.allclose(once[0], once[1])                                 # K different draws of a row
    with pytest.raises(ValueError, match="warm start"):
        policy.predict_chunk(window, gens(), samples=k, init_chunk=once[::k], init_sigma=0.5)
