"""Episode store: one TensorDict memmap folder per demonstration, published atomically, indexed by a manifest.

On-disk layout (``data/README.md`` is the full reference)::

    <root>/                       e.g. data/drawer/
      manifest.json               the index: task, rate, schema, one entry per episode (meta + file checksums)
      .lock                       fcntl.flock target serialising manifest updates across processes
      episodes/ep_000000/         TensorDict.memmap folder (meta.json + <key>.memmap) + episode.json
      .tmp/<uuid>/, <uuid>.lock   episodes being written (a crash leaves them; the next open removes them)
      stats.safetensors           normalisation stats (admitdiff.data.stats)

Write protocol of :meth:`EpisodeStore.append_episode` (crash-safe, SIGKILL included):
    1. validate the TensorDict (required keys, shapes, finite floats) and the metadata;
    2. ``TensorDict.memmap`` into ``.tmp/<uuid>/`` while holding ``flock`` on ``.tmp/<uuid>.lock``
       (the lock dies with the process, which is how the next ``open`` knows the folder is abandoned);
    3. fsync + sha256 every file;
    4. under the store lock: ``os.replace`` the folder to ``episodes/ep_<index>``, then write the manifest
       atomically (tmp file + fsync + ``os.replace`` + fsync of the folder). The manifest is the single
       source of truth: an episode exists iff the manifest lists it.

Integrity policy: :meth:`EpisodeStore.open` checks that every listed file exists with its recorded size
(cheap, catches truncation); :meth:`EpisodeStore.episode` hashes an episode's files the first time this
store object loads it (catches same-size corruption before any tensor is returned);
:meth:`EpisodeStore.verify` hashes everything. Any mismatch raises :class:`StoreCorruptError` naming the file.

Episode ids (``keys.EPISODE``) and step indices (``keys.STEP``) are not stored in the memmap: the id is the
episode's position in the manifest (assigned at publication, so concurrent writers never collide) and both
are added to every TensorDict the store returns.
"""

from __future__ import annotations

import dataclasses
import json
import math
import operator
import os
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from tensordict import TensorDict, TensorDictBase

from admitdiff import keys
from admitdiff.fileio import atomic_write_bytes, flock, fsync_path, owner_lock, sha256_file

__all__ = [
    "EpisodeStore", "EpisodeMeta", "StoreCorruptError", "validate_episode",
    "REQUIRED_KEYS", "IMAGE_KEYS", "DEFAULT_RATE_HZ", "STATS_FILE", "MANIFEST_FILE", "key_str",
]

FORMAT = "admitdiff-episode-store"
FORMAT_VERSION = 1
MANIFEST_FILE = "manifest.json"
LOCK_FILE = ".lock"
TMP_DIR = ".tmp"
EPISODES_DIR = "episodes"
EPISODE_JSON = "episode.json"
STATS_FILE = "stats.safetensors"
DEFAULT_RATE_HZ = 1.0 / keys.POLICY_DT  # 10 Hz: policy, images and labels

# Required per-step entries: key -> trailing shape (after the time axis T). All floating point.
REQUIRED_KEYS: dict[str, tuple[int, ...]] = {
    keys.EE_POS: (keys.POS_DIM,),          # m, world
    keys.EE_ROT6D: (keys.ROT6D_DIM,),      # rotation6d, world
    keys.FINGERS: (keys.FINGER_DIM,),      # rad
    keys.WRENCH: (6,),                     # [N | N*m], world, FORCE SIGN of keys.py
    keys.ACTION: (keys.ACTION_DIM,),       # [pos | rot6d | fingers | force], see keys.ACTION_SLICES
}
IMAGE_KEYS = (keys.IMAGE_GLOBAL, keys.IMAGE_PALM)  # optional, uint8 (T, C, H, W)
IMAGE_CHANNELS = (1, 3)
RESERVED_KEYS = (keys.EPISODE, keys.STEP)          # assigned by the store, rejected at append


class StoreCorruptError(RuntimeError):
    """A store file is missing, truncated, altered or unparsable. ``path`` names the offending file."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        super().__init__(f"corrupt episode store file {self.path}: {problem}")


def key_str(key: str | tuple[str, ...]) -> str:
    """Flat string of a (possibly nested) TensorDict key: ``("a", "b") -> "a/b"``."""
    return key if isinstance(key, str) else "/".join(key)


@dataclasses.dataclass
class EpisodeMeta:
    """Per-episode metadata written to the manifest.

    seed     the environment seed of the episode (resume and de-duplication use it).
    success  the task's success flag. Failed demonstrations are kept, marked ``success=False``.
    task     task name; must equal the store's task.
    rate_hz  step rate of the stored sequences (policy rate, 10 Hz); must equal the store's rate.
    params   randomised scene parameters, a flat ``{name: float}`` dict (SI units in the names, e.g.
             ``"board_height_m"``).
    info     free-form JSON-serialisable dict (demonstrator name, gains file, notes...).
    """

    seed: int
    success: bool
    task: str
    rate_hz: float = DEFAULT_RATE_HZ
    params: dict[str, float] = dataclasses.field(default_factory=dict)
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise TypeError(f"EpisodeMeta.seed must be an int, got {self.seed!r}")
        if not isinstance(self.success, bool):
            raise TypeError(f"EpisodeMeta.success must be a bool, got {self.success!r}")
        if not isinstance(self.task, str) or not self.task:
            raise ValueError(f"EpisodeMeta.task must be a non-empty str, got {self.task!r}")
        if not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"EpisodeMeta.rate_hz must be a positive finite number (Hz), got {self.rate_hz!r}")
        self.rate_hz = float(self.rate_hz)
        if not isinstance(self.params, Mapping):
            raise TypeError(f"EpisodeMeta.params must be a flat dict of floats, got {type(self.params).__name__}")
        flat: dict[str, float] = {}
        for name, value in self.params.items():
            if not isinstance(name, str):
                raise TypeError(f"EpisodeMeta.params key {name!r} must be a str")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"EpisodeMeta.params[{name!r}] must be a float (flat dict), got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"EpisodeMeta.params[{name!r}] must be finite, got {value!r}")
            flat[name] = float(value)
        self.params = flat
        if not isinstance(self.info, Mapping):
            raise TypeError(f"EpisodeMeta.info must be a dict, got {type(self.info).__name__}")
        try:
            self.info = json.loads(json.dumps(dict(self.info), allow_nan=False))
        except (TypeError, ValueError) as err:
            raise ValueError(f"EpisodeMeta.info must be JSON-serialisable without NaN/inf: {err}") from err

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# ---- validation -----------------------------------------------------------------------------------------

def validate_episode(episode: TensorDictBase | Mapping[str, Any]) -> TensorDict:
    """Check one episode and return it as a CPU, contiguous TensorDict of batch size ``[T]``.

    Raises ``KeyError`` for a missing required key, ``ValueError`` (naming the key, the expected and the
    actual value) for a wrong shape/dtype, an inconsistent T or a NaN/inf, ``TypeError`` for a non-tensor leaf.
    """
    td = _as_tensordict(episode)
    if td.batch_dims != 1:
        raise ValueError(f"episode must have batch size [T], got {list(td.batch_size)}")
    n_steps = td.batch_size[0]
    if n_steps < 1:
        raise ValueError("episode has T=0 steps; expected at least 1")
    for key in RESERVED_KEYS:
        if key in td.keys():
            raise ValueError(f"episode must not contain {key!r}: episode ids and step indices are assigned "
                             "by the store")
    _check_required(td)
    _check_leaves(td)
    return td.to("cpu").contiguous()


def _as_tensordict(episode: TensorDictBase | Mapping[str, Any]) -> TensorDictBase:
    """The episode as a TensorDict of batch size [T] (a dict's T from its action)."""
    if isinstance(episode, TensorDictBase):
        return episode
    if isinstance(episode, Mapping):
        if keys.ACTION not in episode:
            raise KeyError(f"episode is missing required key {keys.ACTION!r}; got keys {sorted(map(str, episode))}")
        action = episode[keys.ACTION]
        if not isinstance(action, torch.Tensor) or action.dim() < 1:
            raise ValueError(f"episode[{keys.ACTION!r}] must be a (T, {keys.ACTION_DIM}) tensor, got {action!r}")
        n_steps = action.shape[0]
        for name, value in episode.items():
            if isinstance(value, torch.Tensor) and (value.dim() < 1 or value.shape[0] != n_steps):
                raise ValueError(f"episode[{name!r}] has shape {tuple(value.shape)}; expected leading dim "
                                 f"T={n_steps} (from {keys.ACTION!r})")
        return TensorDict(dict(episode), batch_size=[n_steps])
    raise TypeError(f"episode must be a TensorDict or a dict of tensors, got {type(episode).__name__}")


def _check_required(td: TensorDictBase) -> None:
    """The required keys' trailing shapes and dtypes, the images' and the object state's layout."""
    present = set(td.keys())
    for key, trailing in REQUIRED_KEYS.items():
        if key not in present:
            raise KeyError(f"episode is missing required key {key!r} (expected shape (T, "
                           f"{', '.join(map(str, trailing))})); got keys {sorted(map(key_str, td.keys(True, True)))}")
        value = td.get(key)
        if not isinstance(value, torch.Tensor) or tuple(value.shape[1:]) != trailing:
            raise ValueError(f"episode[{key!r}] must have shape (T, {', '.join(map(str, trailing))}), "
                             f"got {tuple(getattr(value, 'shape', ()))}")
        if not value.is_floating_point():
            raise ValueError(f"episode[{key!r}] must be floating point, got {value.dtype}")
    for key in IMAGE_KEYS:
        if key in present:
            img = td.get(key)
            if not isinstance(img, torch.Tensor) or img.dtype != torch.uint8 or img.dim() != 4 \
                    or img.shape[1] not in IMAGE_CHANNELS:
                raise ValueError(f"episode[{key!r}] must be uint8 (T, C, H, W) with C in {IMAGE_CHANNELS}, got "
                                 f"{getattr(img, 'dtype', type(img).__name__)} {tuple(getattr(img, 'shape', ()))}")
    if keys.OBJECT_STATE in present:
        obj = td.get(keys.OBJECT_STATE)
        if not isinstance(obj, torch.Tensor) or obj.dim() != 2 or not obj.is_floating_point():
            raise ValueError(f"episode[{keys.OBJECT_STATE!r}] must be floating (T, k), got "
                             f"{getattr(obj, 'dtype', None)} {tuple(getattr(obj, 'shape', ()))}")


def _check_leaves(td: TensorDictBase) -> None:
    """Every leaf: a tensor with a storable name, and finite where floating."""
    for key, value in td.items(include_nested=True, leaves_only=True):
        name = key_str(key)
        parts = (key,) if isinstance(key, str) else key
        if any(not p or "/" in p or p.startswith(".") for p in parts):
            raise ValueError(f"episode key {key!r}: names must be non-empty, without '/' and not start with '.'")
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"episode[{name!r}] must be a tensor, got {type(value).__name__} "
                            "(put non-tensor data in EpisodeMeta.info)")
        if value.is_floating_point() or value.is_complex():
            bad = ~torch.isfinite(value)
            if bad.any():
                first = tuple(int(i) for i in bad.nonzero()[0])
                raise ValueError(f"episode[{name!r}] contains {int(bad.sum())} non-finite value(s) (NaN/inf), "
                                 f"first at index {first}")


def _schema_of(td: TensorDictBase) -> dict[str, dict[str, Any]]:
    """Per-step dtype and trailing shape of every leaf, keyed by :func:`key_str`."""
    return {key_str(k): {"dtype": str(v.dtype).removeprefix("torch."), "shape": list(v.shape[1:])}
            for k, v in sorted(td.items(include_nested=True, leaves_only=True), key=lambda kv: key_str(kv[0]))}


def _schema_diff(expected: Mapping[str, Any], actual: Mapping[str, Any]) -> str:
    lines = [f"missing key {k!r}" for k in expected if k not in actual]
    lines += [f"unexpected key {k!r}" for k in actual if k not in expected]
    lines += [f"{k!r}: expected {expected[k]}, got {actual[k]}" for k in expected if k in actual
              and expected[k] != actual[k]]
    return "; ".join(lines)


def _atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1, allow_nan=False).encode())


# ---- the store ----------------------------------------------------------------------------------------------

class EpisodeStore:
    """Append-only store of demonstration episodes under ``root`` (see the module docstring).

    Use :meth:`create`, :meth:`open` or :meth:`open_or_create`; not the constructor. The object holds a
    snapshot of the manifest: :meth:`append_episode` and :meth:`refresh` update it (other processes may
    append in the meantime).
    """

    def __init__(self, root: Path, manifest: dict[str, Any]):
        self._root = root
        self._manifest = manifest
        self._verified: set[int] = set()   # episodes whose files were hashed by this object

    # ---- construction -----------------------------------------------------------------------------------
    @classmethod
    def create(cls, root: str | os.PathLike, task: str, rate_hz: float = DEFAULT_RATE_HZ, *,
               exist_ok: bool = False) -> "EpisodeStore":
        """Create an empty store for ``task`` at ``rate_hz`` (Hz). With ``exist_ok`` an existing store of the
        same task and rate is opened instead; a different one raises ``ValueError``."""
        if not isinstance(task, str) or not task:
            raise ValueError(f"task must be a non-empty str, got {task!r}")
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive finite number (Hz), got {rate_hz!r}")
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        with flock(root / LOCK_FILE):
            if (root / MANIFEST_FILE).exists():
                if not exist_ok:
                    raise FileExistsError(f"an episode store already exists at {root}")
                existing = _read_manifest(root)
                if existing["task"] != task or not math.isclose(existing["rate_hz"], rate_hz):
                    raise ValueError(f"store at {root} is task={existing['task']!r} rate_hz={existing['rate_hz']}; "
                                     f"requested task={task!r} rate_hz={rate_hz}")
            else:
                (root / EPISODES_DIR).mkdir(exist_ok=True)
                (root / TMP_DIR).mkdir(exist_ok=True)
                _atomic_write_json(root / MANIFEST_FILE, {
                    "format": FORMAT, "version": FORMAT_VERSION, "task": task, "rate_hz": float(rate_hz),
                    "schema": None, "episodes": []})
        return cls.open(root)

    @classmethod
    def open_or_create(cls, root: str | os.PathLike, task: str, rate_hz: float = DEFAULT_RATE_HZ) -> "EpisodeStore":
        """What a collection worker calls: safe when several workers start at once."""
        return cls.create(root, task, rate_hz, exist_ok=True)

    @staticmethod
    def exists(root: str | os.PathLike) -> bool:
        """True if ``root`` holds a store (its manifest)."""
        return (Path(root) / MANIFEST_FILE).is_file()

    @classmethod
    def open(cls, root: str | os.PathLike, *, cleanup: bool = True) -> "EpisodeStore":
        """Open an existing store, remove what crashed writers left (``cleanup``) and check file sizes.

        Raises ``FileNotFoundError`` if there is no store, :class:`StoreCorruptError` naming the file if the
        manifest is unreadable or a listed file is missing or has the wrong size.
        """
        root = Path(root)
        if not (root / MANIFEST_FILE).is_file():
            raise FileNotFoundError(f"no episode store at {root} (missing {MANIFEST_FILE}); "
                                    "create one with EpisodeStore.create(root, task)")
        store = cls(root, _read_manifest(root))
        if cleanup:
            store._cleanup()
        for index in range(store.num_episodes):
            store._check_sizes(index)
        return store

    def refresh(self) -> None:
        """Re-read the manifest (episodes appended by other processes) and size-check the new episodes."""
        old = self.num_episodes
        self._manifest = _read_manifest(self._root)
        for index in range(old, self.num_episodes):
            self._check_sizes(index)

    # ---- properties -----------------------------------------------------------------------------------------
    @property
    def root(self) -> Path:
        return self._root

    @property
    def task(self) -> str:
        return self._manifest["task"]

    @property
    def rate_hz(self) -> float:
        """Step rate of every stored sequence, Hz."""
        return float(self._manifest["rate_hz"])

    @property
    def num_episodes(self) -> int:
        return len(self._manifest["episodes"])

    def __len__(self) -> int:
        return self.num_episodes

    @property
    def schema(self) -> dict[str, dict[str, Any]] | None:
        """``{key: {"dtype", "shape"}}`` per-step layout shared by all episodes (None while empty)."""
        return self._manifest["schema"]

    @property
    def num_steps(self) -> int:
        return sum(ep["length"] for ep in self._manifest["episodes"])

    # ---- queries ----------------------------------------------------------------------------------------------
    def _entry(self, index: int) -> dict[str, Any]:
        try:
            position = operator.index(index)   # int, numpy or 0-d torch integer
        except TypeError:
            raise TypeError(f"episode index must be an integer, got {index!r}") from None
        if isinstance(index, bool) or not 0 <= position < self.num_episodes:
            raise IndexError(f"episode index {index!r} out of range [0, {self.num_episodes})")
        return self._manifest["episodes"][position]

    def episode_meta(self, index: int) -> dict[str, Any]:
        """``{index, length, seed, success, task, rate_hz, params, info, created_unix}`` of one episode."""
        entry = self._entry(index)
        return json.loads(json.dumps({k: v for k, v in entry.items() if k not in ("files", "dir")}))

    def episode_length(self, index: int) -> int:
        return int(self._entry(index)["length"])

    def episode_indices(self, success: bool | None = None) -> list[int]:
        """Indices of all episodes (``success=None``), the successful (True) or the failed (False) ones."""
        return [ep["index"] for ep in self._manifest["episodes"] if success is None or ep["success"] == success]

    def failed_episodes(self) -> list[int]:
        return self.episode_indices(success=False)

    def completed_seeds(self, success: bool | None = None) -> set[int]:
        """Seeds already stored (read fresh from disk, so a resuming collector sees other workers' episodes)."""
        self.refresh()
        return {ep["seed"] for ep in self._manifest["episodes"] if success is None or ep["success"] == success}

    # ---- reading ----------------------------------------------------------------------------------------------
    def episode(self, index: int, *, in_memory: bool = True, verify: bool = True) -> TensorDict:
        """Episode ``index`` as a TensorDict of batch size ``[T]`` with ``keys.EPISODE`` and ``keys.STEP`` added.

        in_memory  True: plain tensors (a copy); False: read-only memmap views of the store's files.
        verify     hash the episode's files against the manifest the first time this object loads it
                   (raises :class:`StoreCorruptError` naming the file).
        """
        entry = self._entry(index)
        index = entry["index"]
        ep_dir = self._root / entry["dir"]
        self._check_sizes(index)
        if verify and index not in self._verified:
            for rel, rec in entry["files"].items():
                digest = sha256_file(ep_dir / rel)
                if digest != rec["sha256"]:
                    raise StoreCorruptError(ep_dir / rel, f"sha256 {digest} differs from the manifest's "
                                            f"{rec['sha256']} (bytes altered after writing)")
            self._verified.add(index)
        try:
            loaded = TensorDict.load_memmap(ep_dir)
        except Exception as err:  # tensordict raises various types on a bad meta.json
            raise StoreCorruptError(ep_dir / "meta.json", f"cannot load the TensorDict memmap: {err}") from err
        if list(loaded.batch_size) != [entry["length"]] or _schema_of(loaded) != self.schema:
            raise StoreCorruptError(ep_dir / "meta.json", f"content {list(loaded.batch_size)} "
                                    f"{_schema_of(loaded)} disagrees with the manifest (length {entry['length']}, "
                                    f"schema {self.schema})")
        td = loaded.to_tensordict() if in_memory else loaded.copy()  # copy(): new keys never touch the files
        n_steps = entry["length"]
        td.set(keys.EPISODE, torch.full((n_steps,), index, dtype=torch.int64))
        td.set(keys.STEP, torch.arange(n_steps, dtype=torch.int64))
        return td

    def verify(self) -> None:
        """Hash every file of every episode; raise :class:`StoreCorruptError` on the first mismatch."""
        self._verified.clear()
        for index in range(self.num_episodes):
            self.episode(index, in_memory=False, verify=True)

    # ---- writing ----------------------------------------------------------------------------------------------
    def append_episode(self, episode: TensorDictBase | Mapping[str, Any], meta: EpisodeMeta, *,
                       allow_duplicate_seed: bool = False,
                       on_file_written: Callable[[str], None] | None = None) -> int:
        """Validate, write and publish one episode atomically; return its index (= its ``keys.EPISODE`` id).

        Safe against SIGKILL at any point (the episode is either fully listed or absent) and against other
        processes appending to the same store. A seed already in the store raises ``ValueError`` unless
        ``allow_duplicate_seed``. ``on_file_written(relpath)`` is called after each file is fsynced and hashed
        (progress reporting).
        """
        if not isinstance(meta, EpisodeMeta):
            raise TypeError(f"meta must be an EpisodeMeta, got {type(meta).__name__}")
        if meta.task != self.task:
            raise ValueError(f"meta.task={meta.task!r} but the store at {self._root} holds task {self.task!r}")
        if not math.isclose(meta.rate_hz, self.rate_hz):
            raise ValueError(f"meta.rate_hz={meta.rate_hz} Hz but the store's rate is {self.rate_hz} Hz")
        td = validate_episode(episode)
        schema = _schema_of(td)
        self.refresh()
        self._check_publishable(schema, meta.seed, allow_duplicate_seed)

        tmp_root = self._root / TMP_DIR
        tmp_root.mkdir(exist_ok=True)
        # The owner lock is taken BEFORE the folder exists, so a cleaner never sees an unowned live folder.
        with owner_lock(tmp_root) as name:
            tmp_dir = tmp_root / name
            try:
                td.memmap(prefix=str(tmp_dir), num_threads=0)
                _atomic_write_json(tmp_dir / EPISODE_JSON, meta.to_json())
                files: dict[str, dict[str, Any]] = {}
                for path in sorted(p for p in tmp_dir.rglob("*") if p.is_file()):
                    rel = path.relative_to(tmp_dir).as_posix()
                    fsync_path(path)
                    files[rel] = {"size": path.stat().st_size, "sha256": sha256_file(path)}
                    if on_file_written is not None:
                        on_file_written(rel)
                for sub in sorted((p for p in tmp_dir.rglob("*") if p.is_dir()), reverse=True):
                    fsync_path(sub)
                fsync_path(tmp_dir)
                index = self._publish(tmp_dir, td.batch_size[0], schema, meta, files, allow_duplicate_seed)
            finally:
                shutil.rmtree(tmp_dir, ignore_errors=True)  # no-op once published (renamed away)
        self._verified.add(index)
        return index

    def _check_publishable(self, schema: dict[str, Any], seed: int, allow_duplicate_seed: bool) -> None:
        if self.schema is not None and schema != self.schema:
            raise ValueError(f"episode layout differs from the store's: {_schema_diff(self.schema, schema)}")
        if not allow_duplicate_seed and any(ep["seed"] == seed for ep in self._manifest["episodes"]):
            raise ValueError(f"seed {seed} is already in the store at {self._root} "
                             "(pass allow_duplicate_seed=True to store it again)")

    def _publish(self, tmp_dir: Path, n_steps: int, schema: dict[str, Any], meta: EpisodeMeta,
                 files: dict[str, Any], allow_duplicate_seed: bool) -> int:
        with flock(self._root / LOCK_FILE):
            manifest = _read_manifest(self._root)   # fresh: another process may have published meanwhile
            self._manifest = manifest
            self._check_publishable(schema, meta.seed, allow_duplicate_seed)
            index = len(manifest["episodes"])
            rel_dir = f"{EPISODES_DIR}/ep_{index:06d}"
            target = self._root / rel_dir
            if target.exists():   # left by a writer killed between the rename and the manifest write
                shutil.rmtree(target)
            (self._root / EPISODES_DIR).mkdir(exist_ok=True)
            os.replace(tmp_dir, target)
            fsync_path(self._root / EPISODES_DIR)
            new = dict(manifest)
            new["schema"] = schema
            new["episodes"] = manifest["episodes"] + [{
                "index": index, "dir": rel_dir, "length": int(n_steps), **meta.to_json(),
                "created_unix": time.time(), "files": files}]
            _atomic_write_json(self._root / MANIFEST_FILE, new)
            self._manifest = new
        return index

    # ---- integrity and cleanup -------------------------------------------------------------------------------
    def _check_sizes(self, index: int) -> None:
        entry = self._manifest["episodes"][index]
        ep_dir = self._root / entry["dir"]
        for rel, rec in entry["files"].items():
            path = ep_dir / rel
            try:
                size = path.stat().st_size
            except FileNotFoundError:
                raise StoreCorruptError(path, f"missing (listed in {MANIFEST_FILE} for episode {index})") from None
            if size != rec["size"]:
                raise StoreCorruptError(path, f"size {size} bytes, the manifest says {rec['size']} "
                                        "(truncated or overwritten)")

    def _cleanup(self) -> None:
        """Remove temp folders of dead writers, unlisted episode folders and stale manifest temp files."""
        tmp_root = self._root / TMP_DIR
        if tmp_root.is_dir():
            for lock in sorted(tmp_root.glob("*.lock")):
                with flock(lock, blocking=False) as acquired:
                    if acquired:   # owner is gone (flock dies with its process, SIGKILL included)
                        shutil.rmtree(tmp_root / lock.stem, ignore_errors=True)
                        lock.unlink(missing_ok=True)
            for folder in sorted(p for p in tmp_root.iterdir() if p.is_dir()):
                # Writers create the lock before the folder: a folder whose lock is gone is orphaned.
                if not (tmp_root / f"{folder.name}.lock").exists():
                    shutil.rmtree(folder, ignore_errors=True)
        with flock(self._root / LOCK_FILE):
            self._manifest = _read_manifest(self._root)
            listed = {ep["dir"] for ep in self._manifest["episodes"]}
            ep_root = self._root / EPISODES_DIR
            if ep_root.is_dir():
                for folder in ep_root.iterdir():
                    if f"{EPISODES_DIR}/{folder.name}" not in listed:
                        shutil.rmtree(folder, ignore_errors=True)
            for stale in self._root.glob(f".{MANIFEST_FILE}.*.tmp"):
                stale.unlink(missing_ok=True)


def _read_manifest(root: Path) -> dict[str, Any]:
    path = root / MANIFEST_FILE
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise StoreCorruptError(path, f"not valid JSON ({err})") from err
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise StoreCorruptError(path, f"not an {FORMAT} manifest")
    if manifest.get("version") != FORMAT_VERSION:
        raise StoreCorruptError(path, f"format version {manifest.get('version')!r}, this code reads "
                                f"{FORMAT_VERSION}")
    for field in ("task", "rate_hz", "schema", "episodes"):
        if field not in manifest:
            raise StoreCorruptError(path, f"missing field {field!r}")
    return manifest
