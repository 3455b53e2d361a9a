"""Models: U-Net with fusion and heads, encoders, normalizer, configs, and the policy facade."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from admitdiff import keys
from admitdiff.models import AdmitDiffPolicy, EncoderConfig, MinMaxNormalizer, PolicyConfig, UNetConfig
from admitdiff.models.config import HEAD_SLICES, DDPMConfig, EDMConfig
from admitdiff.models.encoders import ObservationEncoder, ResNet, SpatialSoftmax, center_crop, random_crop
from admitdiff.models.normalizer import unit_stats
from admitdiff.models.heads import MultiLevelFusion, PredictionHead
from admitdiff.models.unet1d import ConditionalUnet1D

SMALL_UNET = UNetConfig(down_dims=(16, 32, 64), time_embed_dim=16)
SMALL_ENC = EncoderConfig(image_shape=(3, 32, 32), crop_shape=(28, 28), lowdim_hidden_dim=16, lowdim_feature_dim=8)


def config(**kw) -> PolicyConfig:
    base = dict(cameras=(), unet=SMALL_UNET, encoder=SMALL_ENC, edm=EDMConfig(num_steps=2),
                ddpm=DDPMConfig(num_inference_steps=3))
    base.update(kw)
    return PolicyConfig(**base)


def stats_for(cfg: PolicyConfig, lo: float = -2.0, hi: float = 3.0) -> dict[str, torch.Tensor]:
    out = {}
    for k in cfg.normalized_dims():
        d = keys.ACTION_DIM if k == keys.ACTION else cfg.obs_spec()[k][0]
        out[f"{k}.min"], out[f"{k}.max"] = torch.full((d,), lo), torch.full((d,), hi)
    for k, c in cfg.image_channels().items():
        out[f"{k}.mean"], out[f"{k}.std"] = torch.full((c,), 0.5), torch.full((c,), 0.25)
    return out


def obs_window(cfg: PolicyConfig, b: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    out = {}
    for k, shape in cfg.obs_spec().items():
        if len(shape) == 3:
            out[k] = torch.randint(0, 256, (b, cfg.obs_horizon, *shape), generator=g, dtype=torch.uint8)
        else:
            out[k] = torch.rand(b, cfg.obs_horizon, *shape, generator=g)
    return out


def make_policy(**kw) -> AdmitDiffPolicy:
    cfg = config(**kw)
    p = AdmitDiffPolicy(cfg)
    p.set_stats(stats_for(cfg))
    return p.eval()


# ---- U-Net, fusion, heads -------------------------------------------------------------------------------
@pytest.mark.parametrize("fusion", ["sum", "concat"])
def test_unet_shapes_with_fusion_and_heads(fusion):
    heads = {n: sl.stop - sl.start for n, sl in HEAD_SLICES.items()}
    net = ConditionalUnet1D(28, 10, 16, UNetConfig(down_dims=(16, 32, 64), time_embed_dim=16, fusion=fusion), heads)
    out = net(torch.randn(3, 16, 28), torch.rand(3), torch.randn(3, 10))
    assert out.shape == (3, 16, 28)
    assert net.fusion is not None and len(net.fusion.proj) == 2          # one per up-sampling level
    assert list(net.head.heads) == ["pose", "fingers", "force"]
    with pytest.raises(ValueError, match=r"expected \(B, T=16, D=28\), got \(3, 8, 28\)"):
        net(torch.randn(3, 8, 28), torch.rand(3), torch.randn(3, 10))


def test_prediction_head_steps_channels_down_by_halves():
    def widths(head):
        return [(c.in_channels, c.out_channels) for c in head.layers.modules() if isinstance(c, nn.Conv1d)]

    assert widths(PredictionHead(256, 9, kernel_size=5)) == [(256, 128), (128, 64), (64, 32), (32, 9)]
    # a narrow network never squeezes below the head's output dim (no rank bottleneck before the output)
    assert widths(PredictionHead(64, 16, kernel_size=5)) == [(64, 32), (32, 16), (16, 16), (16, 16)]
    assert not any(isinstance(m, nn.GroupNorm) for m in PredictionHead(64, 16, 5).modules())
    # beside the stack, a zero-initialized linear read-out: at initialization the head IS the 4-conv stack
    head = PredictionHead(64, 16, 5)
    x = torch.randn(2, 64, 16)
    assert (head.skip.in_channels, head.skip.out_channels) == (64, 16)
    torch.testing.assert_close(head(x), head.layers(x))


def test_each_head_writes_exactly_its_action_slice():
    torch.manual_seed(0)
    heads = {n: sl.stop - sl.start for n, sl in HEAD_SLICES.items()}
    net = ConditionalUnet1D(28, 10, 16, SMALL_UNET, heads).eval().requires_grad_(False)
    args = (torch.randn(2, 16, 28), torch.rand(2), torch.randn(2, 10))
    base = net(*args)
    net.head.heads["fingers"].layers[-1].bias += 1.0
    diff = (net(*args) - base).abs().amax(dim=(0, 1))                     # (28,)
    assert torch.allclose(diff[keys.ACTION_FINGERS], torch.ones(16))
    assert float(diff[keys.ACTION_POSE].max()) == 0 and float(diff[keys.ACTION_FORCE].max()) == 0


def test_multi_level_fusion_resamples_every_level_to_the_horizon():
    fusion = MultiLevelFusion([64, 32], 16, 16, "sum")
    out = fusion([torch.randn(2, 64, 4), torch.randn(2, 32, 8)])
    assert out.shape == (2, 16, 16)
    with pytest.raises(ValueError, match="expected 2 levels, got 1"):
        fusion([torch.randn(2, 64, 4)])


def test_baseline_unet_has_the_plain_dp_output_and_no_fusion():
    p = make_policy(method="dp", unet=UNetConfig(down_dims=(16, 32), time_embed_dim=16, multi_level_fusion=False,
                                                 multi_head=False))
    assert p.net.unet.fusion is None and p.config.action_dim == 25
    assert not hasattr(p.net.unet.head, "heads")


def test_two_time_network_equals_one_time_network_at_initialization():
    torch.manual_seed(0)
    one = ConditionalUnet1D(28, 10, 16, SMALL_UNET, {"a": 28})
    two = ConditionalUnet1D(28, 10, 16, SMALL_UNET, {"a": 28}, two_time=True)
    missing, unexpected = two.load_state_dict(one.state_dict(), strict=False)
    assert missing and all(k.startswith("s_embed.") for k in missing) and not unexpected
    x, t, c = torch.randn(2, 16, 28), torch.rand(2), torch.randn(2, 10)
    torch.testing.assert_close(two(x, t, c, torch.rand(2)), one(x, t, c))
    with pytest.raises(ValueError, match="stop-time label s"):
        two(x, t, c)


# ---- encoders --------------------------------------------------------------------------------------------
def test_image_encoder_uses_groupnorm_and_crops():
    cfg = config(cameras=("global", "palm"))
    enc = ObservationEncoder(cfg)
    enc.set_stats(stats_for(cfg))
    assert not any(isinstance(m, nn.BatchNorm2d) for m in enc.modules())
    assert any(isinstance(m, nn.GroupNorm) for m in enc.modules())
    obs = obs_window(cfg, 2)
    enc.train()
    a, b = enc.crop(obs)[keys.IMAGE_GLOBAL], enc.crop(obs)[keys.IMAGE_GLOBAL]
    assert a.shape == (2, 2, 3, 28, 28) and not torch.equal(a, b)          # random crops differ
    enc.eval()
    c = enc.crop(obs)[keys.IMAGE_GLOBAL]
    torch.testing.assert_close(c, obs[keys.IMAGE_GLOBAL][..., 2:30, 2:30])  # center crop
    # spatial-softmax head: image_feature_dim (64) per camera + the low-dim MLP's 8
    assert enc(enc.crop(obs)).shape == (2, cfg.obs_horizon * (2 * 64 + 8))


def test_random_crop_takes_a_window_of_the_image():
    img = torch.arange(2 * 1 * 6 * 6).reshape(2, 1, 6, 6)
    out = random_crop(img, (3, 4), torch.Generator().manual_seed(0))
    for i in range(2):
        found = any(torch.equal(out[i], img[i, :, r:r + 3, c:c + 4]) for r in range(4) for c in range(3))
        assert found
    assert torch.equal(center_crop(img, (2, 2)), img[..., 2:4, 2:4])


def test_encoder_scales_uint8_and_normalises_each_channel_with_the_stats():
    cfg = config(cameras=("global",))
    enc = ObservationEncoder(cfg).eval()
    with pytest.raises(KeyError, match=r"the stats have no \['image_global.mean', 'image_global.std'\]"):
        enc.set_stats(unit_stats(cfg.normalized_dims()))
    enc.set_stats({f"{keys.IMAGE_GLOBAL}.mean": torch.tensor([0.5, 0.2, 0.0]),
                   f"{keys.IMAGE_GLOBAL}.std": torch.tensor([0.25, 0.4, 0.0])})   # a flat channel: std floored
    seen = {}

    def hook(module, inputs, output):
        seen["x"] = inputs[0]

    enc.images[keys.IMAGE_GLOBAL].net.conv1.register_forward_hook(hook)
    obs = obs_window(cfg, 1)
    obs[keys.IMAGE_GLOBAL][:] = 255
    enc(enc.crop(obs))
    x = seen["x"]                                     # (To, 3, 28, 28): (1 - mean) / std per channel
    for ch, want in enumerate([(1 - 0.5) / 0.25, (1 - 0.2) / 0.4, (1 - 0.0) * 255]):
        assert torch.allclose(x[:, ch], torch.tensor(want), rtol=1e-6), (ch, float(x[:, ch].mean()), want)
    obs[keys.IMAGE_GLOBAL] = obs[keys.IMAGE_GLOBAL].float()
    with pytest.raises(TypeError, match="expected uint8"):
        enc.crop(obs)


def test_resnet18_config_is_torchvisions_resnet18():
    """widths (64..512) x blocks (2, 2, 2, 2) holds torchvision's ResNet-18 parameters under the same names, and
    with them computes torchvision's features (both with GroupNorm for BatchNorm)."""
    import torchvision

    ref = torchvision.models.resnet18(weights=None, norm_layer=lambda c: nn.GroupNorm(c // 16, c))
    ref.fc = nn.Identity()
    ours = ResNet(3, (64, 128, 256, 512), (2, 2, 2, 2), channels_per_group=16)
    want = {k: v.shape for k, v in ref.state_dict().items()}
    assert {k: v.shape for k, v in ours.state_dict().items()} == want
    ours.load_state_dict(ref.state_dict())
    x = torch.randn(2, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        torch.testing.assert_close(ours(x).mean(dim=(-2, -1)), ref.eval()(x))


def test_spatial_softmax_finds_a_peak_where_it_is():
    """One hot pixel at row r, column c of an (h, w) map: the keypoint is its (x, y) on the [-1, 1] grid."""
    ss = SpatialSoftmax(in_channels=1, num_keypoints=1)
    with torch.no_grad():
        ss.keypoints.weight.fill_(1.0)
        ss.keypoints.bias.zero_()
    h, w = 5, 9
    for r, c in ((0, 0), (4, 8), (1, 6)):
        fmap = torch.zeros(1, 1, h, w)
        fmap[0, 0, r, c] = 50.0                                        # softmax ~ one-hot
        xy = ss(fmap)[0]
        torch.testing.assert_close(xy, torch.tensor([-1 + 2 * c / (w - 1), -1 + 2 * r / (h - 1)]),
                                   atol=1e-6, rtol=0)
    flat = ss(torch.zeros(1, 1, h, w))[0]                             # uniform map: the centre
    torch.testing.assert_close(flat, torch.zeros(2), atol=1e-6, rtol=0)


# ---- normalizer ------------------------------------------------------------------------------------------
def test_normalizer_maps_range_to_unit_interval_and_back():
    stats = {"a.min": torch.tensor([0.0, -1.0, 5.0]), "a.max": torch.tensor([2.0, 3.0, 5.0])}
    n = MinMaxNormalizer.from_stats(stats, {"a": 3})
    x = torch.tensor([[0.0, -1.0, 5.0], [2.0, 3.0, 5.0], [1.0, 1.0, 5.5]])
    y = n.normalize("a", x)
    torch.testing.assert_close(y[:2, :2], torch.tensor([[-1.0, -1.0], [1.0, 1.0]]))
    torch.testing.assert_close(y[:, 2], torch.tensor([0.0, 0.0, 0.5]))     # constant dim: centred, unscaled
    torch.testing.assert_close(n.unnormalize("a", y[:2]), x[:2])
    # a constant dim comes out pinned to its constant, whatever the network put there (sampler noise)
    noisy = y.clone()
    noisy[:, 2] = torch.tensor([0.9, -1.0, 0.5])
    torch.testing.assert_close(n.unnormalize("a", noisy)[:, 2], torch.full((3,), 5.0))
    torch.testing.assert_close(n.unnormalize("a", noisy)[:, :2], x[:, :2])
    assert set(n.state_dict()) == {"ranges.a.center", "ranges.a.scale", "ranges.a.out_scale"}


def test_normalizer_errors_name_the_key():
    with pytest.raises(KeyError, match=r"missing key 'b.min'; available: \['a.max', 'a.min'\]"):
        MinMaxNormalizer.from_stats({"a.min": torch.zeros(1), "a.max": torch.ones(1)}, {"b": 1})
    n = MinMaxNormalizer({"a": 2})
    with pytest.raises(RuntimeError, match="not fitted"):
        n.normalize("a", torch.zeros(2))
    with pytest.raises(ValueError, match="max < min"):
        n.load_stats({"a.min": torch.ones(2), "a.max": torch.zeros(2)})


# ---- configs ---------------------------------------------------------------------------------------------
def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match=r"cameras\[\] must be one of \['global', 'palm'\], got 'left'"):
        PolicyConfig(cameras=("left",))
    with pytest.raises(ValueError, match="obs_horizon - 1 \\+ action_horizon = 17 must be <= pred_horizon = 16"):
        PolicyConfig(action_horizon=16)
    with pytest.raises(ValueError, match="baselines"):
        PolicyConfig(method="dp", force_obs="wrench")
    with pytest.raises(ValueError, match="does not fit method"):
        PolicyConfig(method="dp", sampler="teacher")
    with pytest.raises(ValueError, match=r"unknown UNetConfig field\(s\) \['unet.down_dim'\]"):
        PolicyConfig.from_dict({"unet": {"down_dim": [8]}})


def test_config_json_round_trip_and_derived_layout():
    cfg = PolicyConfig(method="cp", sampler="student", task="wipe", object_state_dim=4)
    again = PolicyConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.action_dim == 25 and again.force_obs == "none"
    assert again.head_names == ("pose", "fingers")
    assert PolicyConfig().obs_spec() == {keys.IMAGE_GLOBAL: (3, 96, 96), keys.IMAGE_PALM: (3, 96, 96),
                                         keys.EE_POS: (3,), keys.EE_ROT6D: (6,), keys.FINGERS: (16,),
                                         keys.WRENCH: (6,)}
    assert PolicyConfig(force_obs="force").lowdim_dims[keys.WRENCH] == 3


def test_force_observation_is_clamped_to_the_training_range():
    """A contact force beyond any in the data reads as the data's extreme (stats [-2, 3] N here): the
    normalized wrench is clamped to [-1, 1]; the other observations are not; None switches it off."""
    p = make_policy()
    obs = obs_window(p.config, 2)
    obs[keys.WRENCH] = torch.tensor([150.0, -80.0, 3.0, 0.5, -2.0, 9.0]).expand(2, 2, 6).clone()  # N, N m
    obs[keys.EE_POS] = torch.full((2, 2, 3), 8.0)  # also outside its range: not clamped
    x = p.prepare_obs(obs)
    assert torch.equal(x[keys.WRENCH][0, 0], torch.tensor([1.0, -1.0, 1.0, 0.0, -1.0, 1.0]))
    assert float(x[keys.EE_POS].max()) == pytest.approx((8.0 - 0.5) / 2.5)
    at_max = dict(obs, **{keys.WRENCH: obs[keys.WRENCH].clamp(-2.0, 3.0)})
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    torch.testing.assert_close(p.predict_chunk(obs, g()), p.predict_chunk(at_max, g()), atol=0, rtol=0)
    off = make_policy(force_obs_clip=None)
    assert float(off.prepare_obs(obs)[keys.WRENCH].max()) == pytest.approx((150.0 - 0.5) / 2.5)
    with pytest.raises(ValueError, match="force_obs_clip must be a positive finite number, got 0"):
        PolicyConfig(force_obs_clip=0)


# ---- policy facade ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("method,sampler", [("admitdiff", "teacher"), ("admitdiff", "student"), ("dp", "ddpm"),
                                            ("cp", "student")])
def test_predict_chunk_layout(method, sampler):
    p = make_policy(method=method, sampler=sampler)
    chunk = p.predict_chunk(obs_window(p.config, 3), torch.Generator().manual_seed(0))
    assert chunk.shape == (3, 16, keys.ACTION_DIM)
    assert p.predicts_force == (method == "admitdiff")
    lo, hi = -2.0, 3.0                                     # clip_sample: inside the stats' range
    assert float(chunk[..., :25].min()) >= lo - 1e-5 and float(chunk[..., :25].max()) <= hi + 1e-5
    if not p.predicts_force:
        assert float(chunk[..., keys.ACTION_FORCE].abs().max()) == 0.0


def test_select_action_queues_obs_and_executes_ta_actions_of_each_chunk():
    p = make_policy(sampler="teacher")
    cfg = p.config
    step_obs = {k: v[:, 0] for k, v in obs_window(cfg, 2).items()}              # (B, ...) one step
    p.reset()
    g = torch.Generator().manual_seed(0)
    actions = [p.select_action(step_obs, g) for _ in range(cfg.action_horizon)]
    window = {k: torch.stack([v, v], dim=1) for k, v in step_obs.items()}       # queue padded with the first obs
    chunk = p.predict_chunk(window, torch.Generator().manual_seed(0))
    for i, a in enumerate(actions):
        assert a.shape == (2, keys.ACTION_DIM)
        torch.testing.assert_close(a, chunk[:, cfg.obs_horizon - 1 + i])
    nxt = p.select_action(step_obs, g)                                           # Ta used up: a new chunk
    assert not torch.equal(nxt, actions[0])
    p.reset()
    single = p.select_action({k: v[0] for k, v in step_obs.items()})
    assert single.shape == (keys.ACTION_DIM,)


def test_missing_camera_and_wrong_horizon_raise_with_expected_and_actual():
    p = make_policy(cameras=("global", "palm"))
    obs = obs_window(p.config, 2)
    del obs[keys.IMAGE_PALM]
    with pytest.raises(KeyError, match=r"missing key 'image_palm': the policy expects .*'image_palm'.*; got"):
        p.predict_chunk(obs)
    obs = obs_window(p.config, 2)
    obs[keys.EE_POS] = torch.rand(2, 3, 3)
    with pytest.raises(ValueError, match=r"'ee_pos': expected shape \(B, To=2, 3\), got \(2, 3, 3\)"):
        p.predict_chunk(obs)
    obs = obs_window(p.config, 2)
    obs[keys.IMAGE_GLOBAL] = obs[keys.IMAGE_GLOBAL][:, :1]
    with pytest.raises(ValueError, match=r"'image_global': expected shape \(B, To=2, 3, 32, 32\), got \(2, 1, 3, 32, 32\)"):
        p.predict_chunk(obs)
    with pytest.raises(ValueError, match=r"action: expected shape \(B, Tp=16, 28\), got \(2, 8, 28\)"):
        p.prepare_actions(torch.zeros(2, 8, 28))


def test_policy_losses_report_every_head():
    torch.manual_seed(0)
    p = make_policy(sampler="teacher").train()
    batch = obs_window(p.config, 4)
    batch[keys.ACTION] = torch.rand(4, 16, 28)
    batch[keys.PAD_MASK] = torch.ones(4, 16, dtype=torch.bool)
    out = p.compute_loss(batch)
    assert set(out) == {"loss", "pose", "fingers", "force"}
    torch.testing.assert_close(out["loss"], out["pose"] + out["fingers"] + out["force"])
    out["loss"].backward()
    dp = make_policy(method="dp").train()
    assert set(dp.compute_loss(batch)) == {"loss", "pose", "fingers"}
    with pytest.raises(RuntimeError, match="distillation_loss"):
        make_policy(sampler="student").compute_loss(batch)


def test_evaluation_counts():
    assert make_policy(sampler="teacher", edm=EDMConfig(num_steps=100)).num_network_evaluations() == 199
    assert make_policy(sampler="student").num_network_evaluations() == 1
    assert make_policy(method="dp", ddpm=DDPMConfig()).num_network_evaluations() == 100


def test_nearest_upsampling_has_no_checkerboard_on_a_constant_input():
    """A constant feature map through the U-Net's up-sampling: Diffusion Policy's ConvTranspose1d(4, stride 2,
    padding 1) alternates between c (w1 + w3) and c (w0 + w2) in the interior (the checkerboard of Odena et
    al. 2016, here a period-2 zigzag along the chunk); nearest repeat + Conv1d(3) gives c (w0 + w1 + w2)."""
    from admitdiff.models.unet1d import _upsample

    torch.manual_seed(0)
    x = torch.full((1, 1, 8), 2.0)
    for kind in ("transpose", "nearest"):
        up = _upsample(1, kind)
        with torch.no_grad():
            y = up(x)[0, 0, 2:-2]                                  # (12,) interior of the (16,) output
        conv = up if kind == "transpose" else up[1]
        w, b = conv.weight.detach().flatten(), conv.bias.detach()
        if kind == "transpose":
            torch.testing.assert_close(y[0::2], (2.0 * (w[1] + w[3]) + b).expand(6))
            torch.testing.assert_close(y[1::2], (2.0 * (w[0] + w[2]) + b).expand(6))
            assert float((y[0] - y[1]).abs()) > 1e-3               # random weights: a zigzag
        else:
            torch.testing.assert_close(y, (2.0 * w.sum() + b).expand(12))
