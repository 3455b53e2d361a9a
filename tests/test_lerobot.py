"""LeRobot datasets both ways (admitdiff/data/lerobot.py): export -> import round trips, the library's own loader
on the export, a foreign dataset without observation.wrench (refused, then imported force-blind)."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")   # everything here is local: never ask the Hub
os.environ.setdefault("SVT_LOG", "1")

import subprocess  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

pytest.importorskip("ledataset", reason="needs the optional extra: pip install 'admitdiff[lerobot]' "
                    "(requirements-lerobot.txt)")

from ledataset.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata  # noqa: E402

from admitdiff import keys  # noqa: E402
from admitdiff.data import EpisodeStore, load_stats  # noqa: E402
from admitdiff.data.lerobot import (ACTION, ACTION_NAMES, CAMERA_FEATURES, STATE, STATE_NAMES, WRENCH,  # noqa: E402
                                    export_lerobot, import_lerobot)
from admitdiff.data.synthetic import make_store  # noqa: E402
from admitdiff.errors import UserError  # noqa: E402

pytestmark = pytest.mark.filterwarnings(   # datasets 4.1 calls float() on LeRobot's (1,)-shaped scalars
    "ignore:Conversion of an array with ndim > 0:DeprecationWarning")

HW = (32, 48)   # small, not square: catches an (H, W) swap


def _psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = ((a.double() - b.double()) ** 2).mean().item()
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def _assert_round_trip(src: EpisodeStore, back: EpisodeStore) -> None:
    """Every low-dimensional value to 1e-6, every image above 35 dB, boundaries, task and metadata intact."""
    assert back.task == src.task and back.rate_hz == src.rate_hz
    assert back.schema == src.schema
    assert back.num_episodes == src.num_episodes
    for i in range(src.num_episodes):
        a, b = src.episode(i), back.episode(i)
        assert back.episode_length(i) == src.episode_length(i)
        meta_a, meta_b = src.episode_meta(i), back.episode_meta(i)
        meta_a.pop("created_unix"), meta_b.pop("created_unix")
        assert meta_b == meta_a
        for key in src.schema:
            x, y = a.get(tuple(key.split("/"))), b.get(tuple(key.split("/")))
            assert y.dtype == x.dtype and y.shape == x.shape, key
            if x.dtype == torch.uint8:
                assert _psnr(x, y) > 35.0, (key, _psnr(x, y))
            else:
                assert (x.double() - y.double()).abs().max().item() <= 1e-6, key
    stats_a, stats_b = load_stats(src.root), load_stats(back.root)
    assert stats_a.keys() == stats_b.keys()
    images = {k for k in src.schema if k.startswith("image_")}
    for name in stats_a:
        key, stat = name.rsplit(".", 1)
        if key not in images:
            torch.testing.assert_close(stats_b[name], stats_a[name], atol=1e-6, rtol=0)
        elif stat in ("mean", "std"):
            # the mp4 is lossy: PSNR > 35 dB bounds the RMS pixel error by 10^(-35/20) (in [0, 1] units), and
            # the channel mean and std of the decoded frames cannot move by more than that RMS error
            # (Cauchy-Schwarz; the triangle inequality on the centred pixels); min / max have no such bound
            torch.testing.assert_close(stats_b[name], stats_a[name], atol=10 ** (-35 / 20), rtol=0)


@pytest.mark.parametrize("images", [False, True], ids=["lowdim", "images"])
def test_synthetic_round_trip(tmp_path, images):
    src = make_store(tmp_path / "store", n_episodes=3, n_steps=12, image_hw=HW if images else None)
    out = export_lerobot(src.root, tmp_path / "lerobot")
    for rel in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes", "data", "README.md"):
        assert (out / rel).exists(), rel
    assert (out / "videos").is_dir() == images
    assert "BY the environment ON the hand" in (out / "README.md").read_text()
    meta = LeRobotDatasetMetadata("admitdiff/drawer", root=out)
    assert meta.info["codebase_version"] == "v3.0" and meta.fps == 10
    assert list(meta.tasks.index) == ["drawer"]
    assert [meta.episodes[i]["length"] for i in range(3)] == [12, 12, 12]
    assert meta.features[STATE]["names"] == STATE_NAMES and meta.features[ACTION]["names"] == ACTION_NAMES
    _assert_round_trip(src, import_lerobot(out, tmp_path / "back"))


def _torchcodec_works() -> bool:
    try:
        from torchcodec.decoders import VideoDecoder  # noqa: F401
    except Exception:   # not installed, or no FFmpeg shared libraries to load
        return False
    return True


@pytest.mark.parametrize("images", [False, True], ids=["lowdim", "video"])
def test_library_loader_reads_the_export(tmp_path, images):
    if images and not _torchcodec_works():
        pytest.skip("the library decodes mp4 with torchcodec, which needs FFmpeg 4-8 shared libraries "
                    "(Debian: libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6)")
    make_store(tmp_path / "store", n_episodes=2, n_steps=10, image_hw=HW if images else None)
    out = export_lerobot(tmp_path / "store", tmp_path / "lerobot", repo_id="test/drawer")
    ds = LeRobotDataset("test/drawer", root=out)
    assert ds.num_episodes == 2 and len(ds) == 20
    for index in (0, 9, 10, 19):
        item = ds[index]
        assert int(item["episode_index"]) == index // 10 and int(item["frame_index"]) == index % 10
        assert item["task"] == "drawer"
        for name, ft in ds.meta.features.items():
            if ft["dtype"] == "video":   # declared (H, W, C); the loader returns (C, H, W) floats in [0, 1]
                h, w, c = ft["shape"]
                assert tuple(item[name].shape) == (c, h, w), name
            else:
                assert tuple(item[name].shape) == (tuple(ft["shape"]) if ft["shape"] != (1,) else ()), name
    assert (set(CAMERA_FEATURES.values()) <= set(ds.meta.features)) == images


def _foreign_dataset(root, with_wrench: bool):
    """A dataset admitdiff did not write: unnamed 25-wide state and action, a camera named 'top' stored as
    PNG images, a natural-language task, a reward feature; with or without observation.wrench."""
    feats = {STATE: {"dtype": "float32", "shape": (25,), "names": None},
             ACTION: {"dtype": "float32", "shape": (25 if not with_wrench else 28,), "names": None},
             "observation.images.top": {"dtype": "image", "shape": (16, 16, 3), "names": ["height", "width",
                                                                                         "channels"]},
             "next.reward": {"dtype": "float32", "shape": (1,), "names": None}}
    if with_wrench:
        feats[WRENCH] = {"dtype": "float32", "shape": (6,), "names": None}
    ds = LeRobotDataset.create("someone/drawer", 10, feats, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for n_steps in (5, 7):
        for t in range(n_steps):
            state = rng.normal(size=25).astype(np.float32)
            state[3:9] = [1, 0, 0, 0, 1, 0]   # rotation6d of the identity
            action = np.concatenate([state, rng.normal(size=3).astype(np.float32)])[:feats[ACTION]["shape"][0]]
            frame = {STATE: state, ACTION: action, "next.reward": np.array([t], np.float32), "task": "open it",
                     "observation.images.top": rng.integers(0, 256, (16, 16, 3), dtype=np.uint8)}
            if with_wrench:
                frame[WRENCH] = rng.normal(size=6).astype(np.float32)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return ds


def test_foreign_dataset_without_wrench(tmp_path):
    root = tmp_path / "foreign"
    _foreign_dataset(root, with_wrench=False)
    with pytest.raises(UserError, match="observation.wrench") as err:
        import_lerobot(root, tmp_path / "store")
    assert "\n" not in str(err.value) and "require_force=False" in str(err.value)
    assert not (tmp_path / "store").exists()

    store = import_lerobot(root, tmp_path / "store", require_force=False,
                           camera_map={"global": "observation.images.top"})
    assert store.task == "open it" and store.num_episodes == 2
    assert [store.episode_length(i) for i in range(2)] == [5, 7]
    hf = LeRobotDataset("someone/drawer", root=root).hf_dataset
    ep = store.episode(1)
    rows = hf.select(range(5, 12))
    state = torch.stack([r[STATE] for r in rows])
    torch.testing.assert_close(torch.cat([ep[keys.EE_POS], ep[keys.EE_ROT6D], ep[keys.FINGERS]], 1), state)
    assert (ep[keys.WRENCH] == 0).all() and (ep[keys.ACTION][:, keys.ACTION_FORCE] == 0).all()
    torch.testing.assert_close(ep[keys.ACTION][:, :25], torch.stack([r[ACTION] for r in rows]))
    img = torch.stack([r["observation.images.top"] for r in rows])   # (T, 3, H, W) floats in [0, 1]
    assert torch.equal(ep[keys.IMAGE_GLOBAL], (img * 255).round().to(torch.uint8))   # PNG: lossless
    torch.testing.assert_close(ep["next.reward"].flatten(), torch.arange(7.0))
    assert store.episode_meta(1)["info"]["source"]["force"].startswith("absent")
    assert (store.root / "stats.safetensors").is_file()


def test_foreign_dataset_with_wrench_and_bad_layout(tmp_path):
    root = tmp_path / "foreign"
    _foreign_dataset(root, with_wrench=True)
    store = import_lerobot(root, tmp_path / "store")
    assert store.episode_meta(0)["info"]["source"]["force"] == "measured"
    assert not (store.episode(0)[keys.WRENCH] == 0).all()
    _break_rotation(root)
    with pytest.raises(UserError, match="'observation.state'.*rotation6d"):
        import_lerobot(root, tmp_path / "store2")


def _break_rotation(root) -> None:
    """Rewrite the state column so that its dimensions 3..8 are no rotation6d (a joint-angle state, say)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = next((root / "data").glob("*/*.parquet"))
    table = pq.read_table(path)
    state = np.stack(table.column(STATE).to_pylist()).astype(np.float32)
    state[:, 3:9] = 3.0
    col = pa.array(list(state), type=table.schema.field(STATE).type)
    pq.write_table(table.set_column(table.schema.get_field_index(STATE), STATE, col), path)


def test_refusals(tmp_path):
    with pytest.raises(UserError, match="not a LeRobot dataset"):
        import_lerobot(tmp_path, tmp_path / "store")
    make_store(tmp_path / "store", n_episodes=1, n_steps=4)
    (tmp_path / "taken").mkdir()
    with pytest.raises(UserError, match="already exists"):
        export_lerobot(tmp_path / "store", tmp_path / "taken")
    with pytest.raises(UserError, match="no episode store"):
        export_lerobot(tmp_path / "nothing", tmp_path / "out")


@pytest.mark.mujoco
@pytest.mark.slow
def test_real_collection_round_trip(tmp_path, robot_models):
    """One scripted drawer demonstration with 64 px images (about 25 s to collect), out and back."""
    out = tmp_path / "drawer"
    cmd = [sys.executable, "-m", "admitdiff.cli", "collect", "--task", "drawer", "--episodes", "1",
           "--image-size", "64", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    src = EpisodeStore.open(out)
    exported = export_lerobot(out, tmp_path / "lerobot", include_failed=True)
    _assert_round_trip(src, import_lerobot(exported, tmp_path / "back"))


def test_the_dataset_command_round_trips_a_store(tmp_path, capsys):
    """`admitdiff dataset export|import --format lerobot` (the CLI over the functions above)."""
    from admitdiff import cli

    src = make_store(tmp_path / "store", n_episodes=2, n_steps=12)
    assert cli.main(["dataset", "export", "--format", "lerobot", str(tmp_path / "store"), str(tmp_path / "ds")]) == 0
    assert (tmp_path / "ds" / "meta" / "info.json").is_file()
    assert cli.main(["dataset", "import", "--format", "lerobot", str(tmp_path / "ds"), str(tmp_path / "back")]) == 0
    back = EpisodeStore.open(tmp_path / "back")
    assert back.num_episodes == src.num_episodes == 2
    torch.testing.assert_close(back.episode(1)[keys.ACTION], src.episode(1)[keys.ACTION], atol=1e-6, rtol=0)
    # a second export onto the same folder is a user's mistake: one line, status 2, the folder named
    capsys.readouterr()
    assert cli.main(["dataset", "export", str(tmp_path / "store"), str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path / "ds") in err[0]
