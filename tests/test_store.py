"""EpisodeStore: round trip across processes, validation, crash safety (SIGKILL), concurrent writers,
integrity checks, and the TorchRL replay-buffer view."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from admitdiff import keys
from admitdiff.data.store import EpisodeMeta, EpisodeStore, StoreCorruptError, validate_episode

sys.path.insert(0, str(Path(__file__).parent))
from data_helpers import TASK, assert_td_equal, make_episode, make_meta  # noqa: E402

TESTS_DIR = Path(__file__).parent
REPO = TESTS_DIR.parent


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(TESTS_DIR), env.get("PYTHONPATH", "")])
    env["OMP_NUM_THREADS"] = "1"
    return env


def _run_child(code: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], env=_child_env(),
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"child failed:\n{proc.stdout}\n{proc.stderr}"
    return proc


def _filled_store(root: Path, n: int = 3, n_steps: int = 6, failed: tuple[int, ...] = ()) -> EpisodeStore:
    store = EpisodeStore.create(root, TASK)
    for e in range(n):
        assert store.append_episode(make_episode(e, n_steps + e), make_meta(e, success=e not in failed)) == e
    return store


# ---- round trip ------------------------------------------------------------------------------------------------

def test_round_trip_in_a_new_process(tmp_path):
    root = tmp_path / "drawer"
    store = _filled_store(root, n=2)
    dump = tmp_path / "dump.pt"
    _run_child("""
        import sys, torch
        from admitdiff.data.store import EpisodeStore
        store = EpisodeStore.open(sys.argv[1])
        out = [store.episode(i).to_dict() for i in range(store.num_episodes)]
        metas = [store.episode_meta(i) for i in range(store.num_episodes)]
        torch.save({"episodes": out, "metas": metas, "rate": store.rate_hz, "task": store.task}, sys.argv[2])
    """, str(root), str(dump))
    got = torch.load(dump, weights_only=True)
    assert got["rate"] == 10.0 and got["task"] == TASK
    for e in range(2):
        expected = make_episode(e, 6 + e)
        expected[keys.EPISODE] = torch.full((6 + e,), e, dtype=torch.int64)
        expected[keys.STEP] = torch.arange(6 + e)
        actual = TensorDict(got["episodes"][e], batch_size=[6 + e])
        assert_td_equal(actual, expected)   # uint8 images, nested and extra keys included
        assert actual[keys.IMAGE_GLOBAL].dtype == torch.uint8
        meta = got["metas"][e]
        assert meta["index"] == e and meta["length"] == 6 + e and meta["seed"] == e and meta["success"] is True
        assert meta["params"] == {"board_height_m": 0.01 * e, "friction": 0.8}
        assert meta["info"] == {"demonstrator": "scripted", "note": f"seed {e}", "gains": [1, 20, 300]}
        assert meta["task"] == TASK and meta["rate_hz"] == 10.0
    # memmap views give the same tensors as in-memory copies
    assert_td_equal(store.episode(1, in_memory=False), store.episode(1))


def test_episode_json_is_written_for_recovery(tmp_path):
    store = _filled_store(tmp_path / "s", n=1)
    ep_json = json.loads((tmp_path / "s" / "episodes" / "ep_000000" / "episode.json").read_text())
    assert ep_json["seed"] == 0 and ep_json["task"] == TASK
    assert store.num_steps == 6


def test_filters_seeds_and_duplicates(tmp_path):
    store = _filled_store(tmp_path / "s", n=4, failed=(1, 3))
    assert store.episode_indices() == [0, 1, 2, 3]
    assert store.episode_indices(success=True) == [0, 2]
    assert store.failed_episodes() == [1, 3]
    assert store.completed_seeds() == {0, 1, 2, 3}
    assert store.completed_seeds(success=True) == {0, 2}
    with pytest.raises(ValueError, match="seed 2 is already"):
        store.append_episode(make_episode(9, 5), make_meta(2))
    assert store.append_episode(make_episode(9, 5), make_meta(2), allow_duplicate_seed=True) == 4
    reopened = EpisodeStore.open(tmp_path / "s")
    assert len(reopened) == 5 and reopened.episode_meta(4)["seed"] == 2
    with pytest.raises(IndexError, match="out of range"):
        reopened.episode(5)
    with pytest.raises(TypeError, match="must be an integer"):
        reopened.episode(1.0)
    assert int(reopened.episode(torch.tensor(3))[keys.EPISODE][0]) == 3   # numpy/torch integers are accepted


def test_create_and_open_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no episode store"):
        EpisodeStore.open(tmp_path / "nothing")
    EpisodeStore.create(tmp_path / "s", TASK)
    with pytest.raises(FileExistsError):
        EpisodeStore.create(tmp_path / "s", TASK)
    with pytest.raises(ValueError, match="task='drawer'"):
        EpisodeStore.open_or_create(tmp_path / "s", "door")
    assert EpisodeStore.open_or_create(tmp_path / "s", TASK).num_episodes == 0


# ---- validation at append ----------------------------------------------------------------------------------

def test_nan_and_inf_rejected_naming_the_key(tmp_path):
    store = EpisodeStore.create(tmp_path / "s", TASK)
    ep = make_episode(0, 5)
    ep[keys.WRENCH][3, 2] = float("nan")
    with pytest.raises(ValueError, match=r"episode\['wrench'\] contains 1 non-finite.*\(3, 2\)"):
        store.append_episode(ep, make_meta(0))
    ep = make_episode(0, 5)
    ep["pos_cmd"][0, 0] = float("inf")
    with pytest.raises(ValueError, match="pos_cmd"):
        store.append_episode(ep, make_meta(0))
    assert store.num_episodes == 0 and not any((tmp_path / "s" / ".tmp").iterdir())


def test_layout_validation(tmp_path):
    ep = make_episode(0, 5)
    del ep[keys.FINGERS]
    with pytest.raises(KeyError, match="missing required key 'fingers'"):
        validate_episode(ep)
    ep = make_episode(0, 5)
    ep[keys.ACTION] = torch.zeros(5, 25)
    with pytest.raises(ValueError, match=r"'action'.*\(T, 28\), got \(5, 25\)"):
        validate_episode(ep)
    ep = make_episode(0, 5)
    ep[keys.IMAGE_PALM] = ep[keys.IMAGE_PALM].float()
    with pytest.raises(ValueError, match="image_palm.*uint8"):
        validate_episode(ep)
    ep = make_episode(0, 5)
    ep[keys.EPISODE] = torch.zeros(5, dtype=torch.int64)
    with pytest.raises(ValueError, match="assigned by the store"):
        validate_episode(ep)
    raw = make_episode(0, 5).to_dict()
    raw["pos_cmd"] = torch.zeros(4, 3)
    with pytest.raises(ValueError, match=r"'pos_cmd'.*leading dim T=5"):
        validate_episode(raw)
    raw = make_episode(0, 5).to_dict()
    assert validate_episode(raw).batch_size == torch.Size([5])   # a plain dict is accepted


def test_meta_and_schema_validation(tmp_path):
    with pytest.raises(TypeError, match="params.*must be a float"):
        EpisodeMeta(seed=0, success=True, task=TASK, params={"nested": {"a": 1.0}})
    with pytest.raises(ValueError, match="rate_hz"):
        EpisodeMeta(seed=0, success=True, task=TASK, rate_hz=0.0)
    with pytest.raises(ValueError, match="JSON"):
        EpisodeMeta(seed=0, success=True, task=TASK, info={"x": object()})
    with pytest.raises(TypeError, match="success"):
        EpisodeMeta(seed=0, success=1, task=TASK)
    store = EpisodeStore.create(tmp_path / "s", TASK)
    with pytest.raises(ValueError, match="holds task 'drawer'"):
        store.append_episode(make_episode(0, 5), EpisodeMeta(seed=0, success=True, task="door"))
    with pytest.raises(ValueError, match="store's rate is 10.0"):
        store.append_episode(make_episode(0, 5), EpisodeMeta(seed=0, success=True, task=TASK, rate_hz=20.0))
    store.append_episode(make_episode(0, 5), make_meta(0))
    with pytest.raises(ValueError, match="missing key 'image_palm'"):
        store.append_episode(make_episode(1, 5).exclude(keys.IMAGE_PALM), make_meta(1))
    other = make_episode(1, 5)
    other[keys.IMAGE_GLOBAL] = torch.zeros(5, 3, 8, 8, dtype=torch.uint8)
    with pytest.raises(ValueError, match=r"'image_global': expected .*\[3, 4, 5\].*\[3, 8, 8\]"):
        store.append_episode(other, make_meta(1))


# ---- integrity -------------------------------------------------------------------------------------------

def test_flipped_bytes_raise_naming_the_file(tmp_path):
    root = tmp_path / "s"
    _filled_store(root, n=2)
    target = root / "episodes" / "ep_000001" / "ee_pos.memmap"
    raw = bytearray(target.read_bytes())
    raw[5] ^= 0xFF
    target.write_bytes(bytes(raw))                   # same size: the cheap open check cannot see it
    store = EpisodeStore.open(root)
    assert_td_equal(store.episode(0), store.episode(0))   # the intact episode still loads
    with pytest.raises(StoreCorruptError, match=r"ep_000001/ee_pos\.memmap.*sha256") as info:
        store.episode(1)
    assert info.value.path == str(target)
    with pytest.raises(StoreCorruptError, match=r"ep_000001/ee_pos\.memmap"):
        EpisodeStore.open(root).verify()


def test_truncated_file_raises_on_open(tmp_path):
    root = tmp_path / "s"
    _filled_store(root, n=2)
    target = root / "episodes" / "ep_000000" / "image_global.memmap"
    with open(target, "r+b") as fh:
        fh.truncate(target.stat().st_size - 7)
    with pytest.raises(StoreCorruptError, match=r"ep_000000/image_global\.memmap: size 353 bytes.*truncated"):
        EpisodeStore.open(root)
    target.unlink()
    with pytest.raises(StoreCorruptError, match=r"image_global\.memmap: missing"):
        EpisodeStore.open(root)


def test_corrupt_manifest_raises(tmp_path):
    root = tmp_path / "s"
    _filled_store(root, n=1)
    (root / "manifest.json").write_text('{"format": "admitdiff-episode-store", "vers')
    with pytest.raises(StoreCorruptError, match=r"manifest\.json: not valid JSON"):
        EpisodeStore.open(root)


# ---- crash safety and concurrency ----------------------------------------------------------------------

_SLOW_WRITER = """
    import sys, time, pathlib
    from admitdiff.data.store import EpisodeStore
    from data_helpers import make_episode, make_meta
    root, marker = sys.argv[1], pathlib.Path(sys.argv[2])
    store = EpisodeStore.open_or_create(root, "drawer")
    state = {"published": 0, "files": 0}
    def slow(rel):
        state["files"] += 1
        time.sleep(0.005)
        if state["published"] == 2 and state["files"] == 3:   # inside the third episode's write
            marker.write_text(rel)
            time.sleep(300)
    for seed in range(100):
        state["files"] = 0
        store.append_episode(make_episode(seed, 6), make_meta(seed), on_file_written=slow)
        state["published"] += 1
"""


def test_sigkill_mid_append_leaves_whole_episodes_and_resumes(tmp_path):
    root, marker = tmp_path / "s", tmp_path / "mid_episode"
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(_SLOW_WRITER), str(root), str(marker)],
                             env=_child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not marker.exists():
            assert child.poll() is None, f"writer exited early: {child.communicate()}"
            assert time.monotonic() < deadline, "writer never reached the third episode"
            time.sleep(0.05)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
    assert child.returncode == -signal.SIGKILL
    leftovers = list((root / ".tmp").iterdir())
    assert any(p.is_dir() for p in leftovers), "the kill should have left a partial episode behind"

    store = EpisodeStore.open(root)
    assert store.num_episodes == 2
    assert list((root / ".tmp").iterdir()) == []                 # temp folder and its lock removed
    store.verify()
    for e in range(2):
        assert_td_equal(store.episode(e).exclude(keys.EPISODE, keys.STEP), make_episode(e, 6))

    target = 5                                                   # resume where the collection stopped
    for seed in range(100):
        if store.num_episodes >= target:
            break
        if seed not in store.completed_seeds():
            store.append_episode(make_episode(seed, 6), make_meta(seed))
    reopened = EpisodeStore.open(root)
    assert reopened.num_episodes == target and reopened.completed_seeds() == set(range(target))
    reopened.verify()
    for e in range(target):
        assert_td_equal(reopened.episode(e).exclude(keys.EPISODE, keys.STEP), make_episode(e, 6))


def test_unlisted_episode_folder_from_a_crash_is_removed(tmp_path):
    # A writer killed between os.replace(tmp -> episodes/ep_N) and the manifest write leaves ep_N unlisted.
    root = tmp_path / "s"
    _filled_store(root, n=2)
    shutil.copytree(root / "episodes" / "ep_000001", root / "episodes" / "ep_000002")
    (root / ".manifest.json.deadbeef.tmp").write_text("{partial")
    store = EpisodeStore.open(root)
    assert store.num_episodes == 2
    assert not (root / "episodes" / "ep_000002").exists() and not (root / ".manifest.json.deadbeef.tmp").exists()
    assert store.append_episode(make_episode(2, 6), make_meta(2)) == 2
    assert_td_equal(store.episode(2).exclude(keys.EPISODE, keys.STEP), make_episode(2, 6))


def test_open_keeps_temp_folders_of_live_writers(tmp_path):
    root = tmp_path / "s"
    store = _filled_store(root, n=1)
    seen = {}

    def reopen_mid_write(rel):
        if not seen:   # another process opening the store while we write must not delete our temp folder
            EpisodeStore.open(root)
            seen["dirs"] = [p for p in (root / ".tmp").iterdir() if p.is_dir()]

    store.append_episode(make_episode(1, 6), make_meta(1), on_file_written=reopen_mid_write)
    assert len(seen["dirs"]) == 1
    assert EpisodeStore.open(root).num_episodes == 2


_WORKER = """
    import sys, time, pathlib
    from admitdiff.data.store import EpisodeStore
    from data_helpers import make_episode, make_meta
    store = EpisodeStore.open_or_create(sys.argv[1], "drawer")
    barrier = pathlib.Path(sys.argv[3])
    (barrier / f"ready_{sys.argv[2]}").touch()
    while not (barrier / "go").exists():   # start appending together so the writes interleave
        time.sleep(0.01)
    for seed in map(int, sys.argv[2].split(",")):
        store.append_episode(make_episode(seed, 4 + seed), make_meta(seed, success=seed % 3 != 0))
"""


def test_two_processes_append_to_one_store(tmp_path):
    root, barrier = tmp_path / "s", tmp_path / "barrier"
    barrier.mkdir()
    children = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(_WORKER), str(root), seeds, str(barrier)],
                                 env=_child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                for seeds in ("0,2,4,6", "1,3,5,7")]
    deadline = time.monotonic() + 120
    while len(list(barrier.glob("ready_*"))) < 2:
        assert all(c.poll() is None for c in children), [c.communicate() for c in children if c.poll() is not None]
        assert time.monotonic() < deadline, "workers never became ready"
        time.sleep(0.02)
    (barrier / "go").touch()
    for child in children:
        out, err = child.communicate(timeout=180)
        assert child.returncode == 0, err
    store = EpisodeStore.open(root)
    assert store.num_episodes == 8 and store.completed_seeds() == set(range(8))
    store.verify()
    for i in range(8):
        seed = store.episode_meta(i)["seed"]
        assert store.episode_meta(i)["success"] == (seed % 3 != 0)
        assert_td_equal(store.episode(i).exclude(keys.EPISODE, keys.STEP), make_episode(seed, 4 + seed))


