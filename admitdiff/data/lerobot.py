"""LeRobot datasets in and out of the episode store, through the LeRobot dataset library itself.

:func:`export_lerobot` writes a store as a LeRobotDataset in the v3.0 layout (``data/`` parquet frames,
``videos/<camera>/`` mp4 per camera, ``meta/`` info, stats, episodes, tasks) with
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize``, plus a dataset card
(``README.md``) and ``meta/admitdiff.json``, our sidecar (the store's exact keys, dtypes and episode
metadata, so that a round trip restores the store; other readers ignore it).
:func:`import_lerobot` reads one back into a new store, including a dataset admitdiff did not write, as
long as it holds the features a policy needs (:data:`REQUIRED`); otherwise it raises a one-line
:class:`~admitdiff.errors.UserError` naming the missing feature.

The library is the standalone ``lerobot-dataset`` package (module ``ledataset``; the full ``lerobot``
package cannot be installed beside the pinned stack), the optional extra ``admitdiff[lerobot]``
(``requirements-lerobot.txt``). It is imported only when a function here runs.

Feature mapping (per 10 Hz step; frames, units and sign as in :mod:`admitdiff.keys`)::

    observation.images.global | palm   video (H, W, 3) uint8  <- keys.IMAGE_GLOBAL | IMAGE_PALM (C, H, W)
    observation.state             (25,)  [ee_pos m (3) | ee_rot6d (6) | fingers rad (16)], world frame
    observation.wrench            (6,)   [force N (3) | torque N*m (3)], world, BY the environment ON the hand
    observation.environment_state (k,)   keys.OBJECT_STATE: simulator-only object state (no real robot has it)
    action                        (28,)  keys.ACTION: [pos m | rot6d | fingers rad | desired force N]
    admitdiff.<key>                      any other per-step store key (demonstrator traces, gains, ...)
"""

from __future__ import annotations

import functools
import io
import json
import math
import os
import shutil
import uuid
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np
import torch
from tensordict import TensorDict

from admitdiff import keys
from admitdiff.data.stats import compute_stats
from admitdiff.data.store import IMAGE_KEYS, EpisodeMeta, EpisodeStore
from admitdiff.errors import UserError

__all__ = ["export_lerobot", "import_lerobot", "STATE", "WRENCH", "ENV_STATE", "ACTION", "CAMERA_FEATURES",
           "STATE_NAMES", "WRENCH_NAMES", "ACTION_NAMES", "REQUIRED", "SIDECAR", "EXTRA_INSTALL"]

EXTRA_INSTALL = "pip install 'admitdiff[lerobot]'"
STATE, WRENCH, ENV_STATE, ACTION = "observation.state", "observation.wrench", "observation.environment_state", "action"
CAMERA_FEATURES = {keys.IMAGE_GLOBAL: "observation.images.global", keys.IMAGE_PALM: "observation.images.palm"}
EXTRA_PREFIX = "admitdiff."
SIDECAR = "meta/admitdiff.json"
SIDECAR_FORMAT = "admitdiff-lerobot"
CARD = "README.md"
LEROBOT_DEFAULT = ("timestamp", "frame_index", "episode_index", "index", "task_index")

_XYZ = ("x", "y", "z")
# rotation6d = [R[:, 0], R[:, 1]] (keys.py): the entries are R00, R10, R20, R01, R11, R21.
_ROT6D = tuple(f"R{row}{col}" for col in (0, 1) for row in range(3))
_POS_NAMES = [f"pos.{a}" for a in _XYZ]
_ROT_NAMES = [f"rot6d.{r}" for r in _ROT6D]
_FINGER_NAMES = [f"fingers.{j}" for j in keys.FINGER_JOINTS]
STATE_NAMES = _POS_NAMES + _ROT_NAMES + _FINGER_NAMES                       # 25
WRENCH_NAMES = [f"force.{a}" for a in _XYZ] + [f"torque.{a}" for a in _XYZ]  # 6
ACTION_NAMES = _POS_NAMES + _ROT_NAMES + _FINGER_NAMES + [f"force.{a}" for a in _XYZ]  # 28, keys.ACTION_SLICES
STATE_PARTS = ((keys.EE_POS, keys.POS_DIM), (keys.EE_ROT6D, keys.ROT6D_DIM), (keys.FINGERS, keys.FINGER_DIM))
#: the features every policy needs (``observation.wrench`` only the force-aware ones), with their widths
REQUIRED = {STATE: len(STATE_NAMES), WRENCH: len(WRENCH_NAMES), ACTION: len(ACTION_NAMES)}

CONVENTION = {
    "units": "SI: m, rad, s, N, N*m",
    "frame": "world, z-up, UR5e base at the origin, table top at z = 0; end-effector = the F/T sensor site",
    "rotation6d": "first two columns of the rotation matrix, [R[:, 0], R[:, 1]] (Zhou et al. 2019)",
    "force_sign": ("observation.wrench is the wrench exerted BY the environment ON the hand, gravity-compensated, "
                   "world frame: pressing the palm down on a table reads force.z > 0. The action's force is the "
                   "desired contact force F_d in the same sign (F_d.z = +10 N asks the surface to push back with "
                   "10 N)."),
    "action": ("[desired EE position 3 | rotation6d 6 | finger joint targets 16 | desired force 3]; admitdiff "
               "labels: pose reached at the end of the step, filtered measured force"),
    "environment_state": "simulator-only low-dimensional object state (task-dependent; no real robot has it)",
}


def _library():
    """The LeRobot dataset library (``ledataset``), imported on first use."""
    try:
        import ledataset.datasets.lerobot_dataset as lr   # noqa: PLC0415 (optional extra)
    except ImportError as err:
        raise UserError(f"LeRobot datasets need the lerobot-dataset library ({err}); install the extra: "
                        f"{EXTRA_INSTALL}") from None
    return lr


# ---- export --------------------------------------------------------------------------------------------

def _extra_keys(schema: Mapping[str, Any]) -> list[str]:
    """Per-step store keys that have no LeRobot feature of their own (exported as ``admitdiff.<key>``)."""
    known = {keys.ACTION, keys.WRENCH, keys.OBJECT_STATE, *IMAGE_KEYS, *(k for k, _ in STATE_PARTS)}
    return [k for k in schema if k not in known]


def _features(schema: Mapping[str, Any]) -> tuple[dict[str, dict], dict[str, str]]:
    """LeRobot features of a store schema, and ``{feature: store key}`` of its extra keys."""
    state_dtype = str(np.result_type(*(schema[k]["dtype"] for k, _ in STATE_PARTS)))
    feats = {STATE: {"dtype": state_dtype, "shape": (len(STATE_NAMES),), "names": STATE_NAMES},
             WRENCH: {"dtype": schema[keys.WRENCH]["dtype"], "shape": (6,), "names": WRENCH_NAMES},
             ACTION: {"dtype": schema[keys.ACTION]["dtype"], "shape": (keys.ACTION_DIM,), "names": ACTION_NAMES}}
    for key, feature in CAMERA_FEATURES.items():
        if key in schema:
            _, h, w = schema[key]["shape"]   # stored (C, H, W); LeRobot declares (H, W, C), always RGB
            feats[feature] = {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
    if keys.OBJECT_STATE in schema:
        k = schema[keys.OBJECT_STATE]["shape"][0]
        feats[ENV_STATE] = {"dtype": schema[keys.OBJECT_STATE]["dtype"], "shape": (k,),
                            "names": [f"object_state.{i}" for i in range(k)]}
    extras = {}
    for key in _extra_keys(schema):
        feature = EXTRA_PREFIX + key.replace("/", ".")   # LeRobot feature names may not hold "/"
        shape = tuple(schema[key]["shape"]) or (1,)      # a scalar per step is LeRobot's shape (1,)
        feats[feature] = {"dtype": schema[key]["dtype"], "shape": shape, "names": None}
        extras[feature] = key
    return feats, extras


def _frames(td: TensorDict, feats: Mapping[str, dict], extras: Mapping[str, str]) -> Iterable[dict]:
    """One ``add_frame`` dict (numpy) per step of a store episode."""
    state = np.concatenate([td.get(k).numpy() for k, _ in STATE_PARTS], axis=1).astype(feats[STATE]["dtype"])
    cols = {STATE: state, WRENCH: td.get(keys.WRENCH).numpy(), ACTION: td.get(keys.ACTION).numpy()}
    if ENV_STATE in feats:
        cols[ENV_STATE] = td.get(keys.OBJECT_STATE).numpy()
    for key, feature in CAMERA_FEATURES.items():
        if feature in feats:
            img = td.get(key).expand(-1, 3, -1, -1)   # gray -> RGB (a no-op for RGB)
            cols[feature] = img.permute(0, 2, 3, 1).numpy()  # (T, H, W, 3): the declared layout
    for feature, key in extras.items():
        value = td.get(tuple(key.split("/"))).numpy()
        cols[feature] = value.reshape(len(value), *feats[feature]["shape"])
    for t in range(td.batch_size[0]):
        yield {name: np.ascontiguousarray(col[t]) for name, col in cols.items()}


def _episode_record(store: EpisodeStore, index: int, lerobot_index: int) -> dict[str, Any]:
    meta = store.episode_meta(index)
    return {"lerobot_episode_index": lerobot_index, "store_index": index, "length": meta["length"],
            "seed": meta["seed"], "success": meta["success"], "params": meta["params"], "info": meta["info"]}


def _sidecar(store: EpisodeStore, extras: Mapping[str, str], records: list[dict], task: str) -> dict[str, Any]:
    return {"format": SIDECAR_FORMAT, "version": 1, "store_task": store.task, "lerobot_task": task,
            "rate_hz": store.rate_hz, "schema": store.schema, "extras": dict(extras), "conventions": CONVENTION,
            "layout": {STATE: STATE_NAMES, WRENCH: WRENCH_NAMES, ACTION: ACTION_NAMES}, "episodes": records}


def _write_card(root: Path, repo_id: str, store: EpisodeStore, info: Mapping[str, Any], task: str) -> None:
    """The dataset card (the library's own card helper looks for a ``lerobot`` package it does not ship)."""
    rows = "\n".join(f"| `{name}` | {ft['dtype']} | {list(ft['shape'])} |" for name, ft in info["features"].items()
                     if name not in LEROBOT_DEFAULT)
    conv = "\n".join(f"- **{k}**: {v}" for k, v in CONVENTION.items())
    text = (f"---\ntags: [LeRobot, admitdiff, force, compliance]\ntask_categories: [robotics]\nconfigs:\n"
            f"- config_name: default\n  data_files: data/*/*.parquet\n---\n\n# {repo_id}\n\n"
            f"Demonstrations of the admitdiff task `{store.task}` (task string: \"{task}\"), simulated UR5e + LEAP "
            f"Hand in MuJoCo with a wrist F/T sensor, {info['total_episodes']} episodes, {info['total_frames']} "
            f"frames at {info['fps']} Hz. Written by admitdiff with the LeRobot dataset library (v3.0 layout).\n\n"
            f"## Conventions\n\n{conv}\n\nPer-dimension names are in `meta/info.json` (`features.*.names`); "
            f"`meta/admitdiff.json` lets admitdiff restore its store exactly.\n\n## Features\n\n"
            f"| feature | dtype | shape |\n|---|---|---|\n{rows}\n")
    (root / CARD).write_text(text)


def _export_episodes(ds: Any, store: EpisodeStore, indices: list[int], feats: dict, extras: dict,
                     task: str) -> list[dict]:
    records = []
    for n, index in enumerate(indices):
        for frame in _frames(store.episode(index), feats, extras):
            frame["task"] = task
            ds.add_frame(frame)
        with warnings.catch_warnings():   # datasets 4.1 calls float() on LeRobot's (1,)-shaped scalars
            warnings.filterwarnings("ignore", "Conversion of an array with ndim > 0", DeprecationWarning)
            # Cameras are encoded one after the other, in this process (see _encoding).
            ds.save_episode(parallel_encoding=False)
        records.append(_episode_record(store, index, n))
    ds.finalize()
    return records


@contextmanager
def _encoding(lr: Any, crf: int | None) -> Iterator[None]:
    """Encode the episode videos at constant-rate factor ``crf`` (None: the library's 30) and quietly.

    ``LeRobotDataset`` passes no quality to its encoder, so its module's ``encode_video_frames`` is wrapped
    for the duration of the export (episodes are encoded in this process: ``parallel_encoding=False``). At
    the library's crf 30, 64 px renders come back at 35.6 dB PSNR, crf 23 at 37 dB for 28 % more bytes
    (4:2:0 chroma caps AV1 near 39 dB)."""
    import av   # noqa: PLC0415 (a dependency of lerobot-dataset)

    os.environ.setdefault("SVT_LOG", "1")   # SVT-AV1 prints its whole configuration per video otherwise
    original, level = lr.encode_video_frames, av.logging.get_level()
    if crf is not None:
        lr.encode_video_frames = functools.partial(original, crf=crf)
    av.logging.set_level(av.logging.ERROR)
    try:
        yield
    finally:
        lr.encode_video_frames = original
        av.logging.set_level(level)


def export_lerobot(store_dir: str | os.PathLike, out_dir: str | os.PathLike, *, repo_id: str | None = None,
                   task: str | None = None, include_failed: bool = False, video_codec: str = "libsvtav1",
                   video_crf: int | None = 23, robot_type: str = "ur5e_leap_hand",
                   overwrite: bool = False) -> Path:
    """Write the store at ``store_dir`` as a LeRobotDataset (v3.0) in ``out_dir``; returns ``out_dir``.

    repo_id        the dataset's Hub id (default ``admitdiff/<task>``); nothing is uploaded.
    task           the LeRobot task string of every frame (default: the store's task name).
    include_failed also export the demonstrations marked failed (default: successful ones only, as training).
    video_codec    ``libsvtav1`` (LeRobot's default), ``h264`` or ``hevc``; mp4 at the store's rate.
    video_crf      the encoder's constant-rate factor (lower = better, larger); None = the library's 30.
    overwrite      replace an existing ``out_dir``; otherwise an existing one is a :class:`UserError`.
    The fps is the store's rate (10 Hz): timestamps are ``frame_index / fps``. Written in a temporary
    sibling folder and renamed into place, so an interrupted export leaves no half dataset at ``out_dir``.
    """
    lr = _library()
    out_dir = Path(out_dir)
    try:
        store = EpisodeStore.open(store_dir)
    except FileNotFoundError as err:
        raise UserError(str(err)) from None
    indices = store.episode_indices(None if include_failed else True)
    if not indices:
        raise UserError(f"{store_dir}: no {'' if include_failed else 'successful '}episodes to export")
    if out_dir.exists() and not overwrite:
        raise UserError(f"{out_dir} already exists; choose another folder or pass overwrite=True")
    fps = store.rate_hz
    if not math.isclose(fps, round(fps)):
        raise UserError(f"{store_dir}: rate {fps} Hz is not a whole number, which LeRobot's fps must be")
    task = task or store.task
    repo_id = repo_id or f"admitdiff/{store.task}"
    feats, extras = _features(store.schema)
    tmp = out_dir.with_name(f".{out_dir.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        ds = lr.LeRobotDataset.create(repo_id, int(round(fps)), feats, root=tmp, robot_type=robot_type,
                                      use_videos=True, vcodec=video_codec)
        with _encoding(lr, video_crf):
            records = _export_episodes(ds, store, indices, feats, extras, task)
        if not any(p.is_file() for p in (tmp / "images").rglob("*")):
            shutil.rmtree(tmp / "images", ignore_errors=True)   # the library's emptied frame folders
        info = json.loads((tmp / "meta" / "info.json").read_text())
        (tmp / SIDECAR).write_text(json.dumps(_sidecar(store, extras, records, task), indent=1, allow_nan=False))
        _write_card(tmp, repo_id, store, info, task)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


# ---- import --------------------------------------------------------------------------------------------

def _open_meta(lr: Any, root: Path, repo_id: str):
    """The library's metadata of the local dataset at ``root`` (checked first: a missing file would make the
    library try to download the dataset from the Hub)."""
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise UserError(f"{root} is not a LeRobot dataset: no meta/info.json")
    version = json.loads(info_path.read_text()).get("codebase_version", "?")
    if not str(version).startswith("v3"):
        raise UserError(f"{root} is a LeRobot {version} dataset; this reads v3.0 (convert it with LeRobot's "
                        "convert_dataset_v21_to_v30)")
    for rel in ("meta/tasks.parquet", "meta/episodes", "data"):
        if not (root / rel).exists():
            raise UserError(f"{root} is not a complete LeRobot v3.0 dataset: {rel} is missing")
    return lr.LeRobotDatasetMetadata(repo_id, root=root)


def _arrow_column(col: Any) -> Any:
    """One parquet column as numpy: (T,) scalars, (T, *shape) vectors and arrays, or a list of images."""
    import pyarrow as pa   # noqa: PLC0415 (a dependency of lerobot-dataset)

    arr = col.combine_chunks()
    if isinstance(arr, pa.ExtensionArray):   # datasets' Array2D..5D
        return arr.to_numpy()
    if pa.types.is_struct(arr.type):         # datasets' Image: {"bytes", "path"}
        from PIL import Image   # noqa: PLC0415

        return [np.asarray(Image.open(io.BytesIO(item["bytes"]))) for item in arr.to_pylist()]
    if pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        return arr.flatten().to_numpy(zero_copy_only=False).reshape(len(arr), -1)
    return arr.to_numpy(zero_copy_only=False)


def _columns(meta: Any, root: Path, episode: int) -> dict[str, Any]:
    """The parquet columns of one episode, in frame order and in their stored dtypes. Read as arrow: the numpy
    formatter of ``datasets`` 4.1 casts floats to float32 and imports torchvision's removed VideoReader."""
    from ledataset.datasets.utils import get_hf_features_from_features, load_nested_dataset  # noqa: PLC0415

    hf = load_nested_dataset(root / "data", features=get_hf_features_from_features(meta.features),
                             episodes=[episode])
    table = hf.with_format("arrow")[:]
    cols = {name: _arrow_column(table.column(name)) for name in table.column_names}
    order = np.argsort(cols["frame_index"], kind="stable")
    return {name: col[order] if isinstance(col, np.ndarray) else [col[i] for i in order]
            for name, col in cols.items()}


def _decode_video(path: Path, start_s: float, timestamps: np.ndarray, fps: float) -> np.ndarray:
    """Frames of one episode from a (possibly multi-episode) mp4: (T, H, W, 3) uint8, decoded with PyAV
    (torchvision 0.29 has no VideoReader, so the library's own "pyav" backend cannot run here)."""
    import av   # noqa: PLC0415 (a dependency of lerobot-dataset)

    want = start_s + np.asarray(timestamps, dtype=np.float64)
    out: list[np.ndarray | None] = [None] * len(want)
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        container.seek(max(0, int(start_s / stream.time_base)), stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            t = float(frame.pts * stream.time_base)
            i = int(np.argmin(np.abs(want - t)))
            if abs(want[i] - t) < 0.5 / fps:
                out[i] = frame.to_ndarray(format="rgb24")
            if t > want[-1] + 0.5 / fps:
                break
    missing = [i for i, f in enumerate(out) if f is None]
    if missing:
        raise UserError(f"{path}: no video frame at {want[missing[0]]:.3f} s ({len(missing)} frame(s) missing)")
    return np.stack(out)


def _named(feature: str, ft: Mapping[str, Any], values: np.ndarray, names: list[str]) -> np.ndarray:
    """The columns ``names`` of a (T, D) feature: by the dataset's per-dimension names when it lists them all,
    else by position when D fits (checked where rotation6d lies); otherwise a :class:`UserError`."""
    values = values.reshape(len(values), -1)
    have = ft.get("names")
    have = have if isinstance(have, list) and all(isinstance(n, str) for n in have) else None
    if have and set(names) <= set(have):
        return values[:, [have.index(n) for n in names]]
    if values.shape[1] != len(names):
        raise UserError(f"feature {feature!r} has shape {tuple(ft['shape'])}, expected ({len(names)},) laid out "
                        f"as {names[0]}..{names[-1]} (or per-dimension names that include them)")
    if names[3:9] == _ROT_NAMES:   # position-only match: reject a layout that is not [pos | rotation6d | ...]
        c0, c1 = values[:, 3:6], values[:, 6:9]
        norms = np.linalg.norm(np.concatenate([c0, c1]), axis=1)
        if np.abs(norms - 1).max() > 0.1 or np.abs((c0 * c1).sum(1)).max() > 0.1:
            raise UserError(f"feature {feature!r}: dimensions 3..8 are not a rotation6d (unit, orthogonal "
                            f"columns); name its dimensions {names[0]}..{names[-1]} in meta/info.json")
    return values


def _check_features(feats: Mapping[str, Any], root: Path, require_force: bool) -> None:
    """Refuse a dataset without a feature of :data:`REQUIRED` (the wrench only if ``require_force``)."""
    for feature in REQUIRED:
        if feature == WRENCH and not require_force:
            continue
        if feature not in feats:
            why = (" (force and torque, N and N*m, by the environment on the hand; import force-blind for DP/CP "
                   "with require_force=False)") if feature == WRENCH else ""
            raise UserError(f"{root}: the dataset lacks the feature {feature!r}{why}; it has "
                            f"{sorted(f for f in feats if f not in LEROBOT_DEFAULT)}")


def _action(cols: Mapping[str, np.ndarray], feats: Mapping[str, Any], require_force: bool) -> np.ndarray:
    ft = feats[ACTION]
    values = np.asarray(cols[ACTION]).reshape(len(cols[ACTION]), -1)
    if require_force and values.shape[1] == keys.ACTION_DIM_NO_FORCE:
        raise UserError(f"feature {ACTION!r} is {keys.ACTION_DIM_NO_FORCE} wide: it has no desired force "
                        f"({', '.join(ACTION_NAMES[-3:])}) that a force-aware policy needs; import force-blind "
                        "for DP/CP with require_force=False")
    if require_force or values.shape[1] == keys.ACTION_DIM or set(ACTION_NAMES) <= set(ft.get("names") or []):
        return _named(ACTION, ft, values, ACTION_NAMES)
    pose_fingers = _named(ACTION, ft, values, ACTION_NAMES[:keys.ACTION_DIM_NO_FORCE])   # no desired force
    return np.concatenate([pose_fingers, np.zeros((len(values), keys.FORCE_DIM), values.dtype)], axis=1)


def _cast(x: np.ndarray, spec: Mapping[str, Any] | None) -> torch.Tensor:
    """numpy -> torch in the store's recorded dtype and per-step shape (float32 for a dataset we did not write)."""
    t = torch.from_numpy(np.ascontiguousarray(x))
    if spec is None:
        return t.float() if t.is_floating_point() else t
    return t.to(getattr(torch, spec["dtype"])).reshape(len(x), *spec["shape"])


def _episode_td(cols: Mapping[str, Any], feats: Mapping[str, Any], images: Mapping[str, np.ndarray],
                side: Mapping[str, Any] | None, require_force: bool) -> TensorDict:
    """One store episode (TensorDict of batch [T]) from one LeRobot episode's columns and decoded images."""
    schema = side["schema"] if side else {}
    n = len(cols["frame_index"])
    state = _named(STATE, feats[STATE], np.asarray(cols[STATE]), STATE_NAMES)
    if WRENCH in feats:
        wrench = _named(WRENCH, feats[WRENCH], np.asarray(cols[WRENCH]), WRENCH_NAMES)
    else:   # force-blind import: the store's layout needs a wrench; zeros, and the episode info says so
        wrench = np.zeros((n, 6), np.float32)
    data = {keys.EE_POS: state[:, :3], keys.EE_ROT6D: state[:, 3:9], keys.FINGERS: state[:, 9:25],
            keys.WRENCH: wrench, keys.ACTION: _action(cols, feats, require_force)}
    if ENV_STATE in feats:
        data[keys.OBJECT_STATE] = np.asarray(cols[ENV_STATE]).reshape(n, -1)
    out = {key: _cast(value, schema.get(key)) for key, value in data.items()}
    for key, hwc in images.items():
        chw = torch.from_numpy(np.ascontiguousarray(hwc.transpose(0, 3, 1, 2)))
        channels = schema.get(key, {}).get("shape", [3])[0]
        out[key] = chw[:, :1].clone() if channels == 1 else chw
    for feature, key in (side["extras"] if side else _foreign_extras(feats)).items():
        out[key] = _cast(np.asarray(cols[feature]), schema.get(key))
    td = TensorDict({}, batch_size=[n])
    for key, value in out.items():
        td.set(tuple(key.split("/")), value)
    return td


def _foreign_extras(feats: Mapping[str, Any]) -> dict[str, str]:
    """Numeric features of a dataset we did not write that map to no store key: kept under their own names."""
    used = {STATE, WRENCH, ENV_STATE, ACTION, *LEROBOT_DEFAULT}
    return {name: name for name, ft in feats.items()
            if name not in used and ft["dtype"] not in ("video", "image", "string")}


def _images(meta: Any, root: Path, cols: Mapping[str, Any], episode: int,
            cameras: Mapping[str, str]) -> dict[str, np.ndarray]:
    """``{store image key: (T, H, W, 3) uint8}`` of one episode, from mp4 (video) or parquet (image) features."""
    out = {}
    for key, feature in cameras.items():
        if meta.features[feature]["dtype"] == "video":
            start = float(meta.episodes[episode][f"videos/{feature}/from_timestamp"])
            out[key] = _decode_video(root / meta.get_video_file_path(episode, feature), start,
                                     cols["timestamp"], meta.fps)
        else:
            frames = [np.asarray(img) for img in cols[feature]]
            out[key] = np.stack([f[..., :3] if f.ndim == 3 else f[..., None].repeat(3, -1) for f in frames])
            if out[key].dtype != np.uint8:   # float images are in [0, 1]
                out[key] = (out[key] * 255).round().clip(0, 255).astype(np.uint8)
    return out


def _read_sidecar(root: Path, meta: Any) -> dict[str, Any] | None:
    """Our ``meta/admitdiff.json``, if the dataset still matches it (same episodes and lengths, its features);
    a dataset edited since (episodes dropped or merged by other tools) is read as a foreign one."""
    path = root / SIDECAR
    if not path.is_file():
        return None
    side = json.loads(path.read_text())
    if side.get("format") != SIDECAR_FORMAT or len(side.get("episodes", [])) != meta.total_episodes:
        return None
    lengths = [int(meta.episodes[i]["length"]) for i in range(meta.total_episodes)]
    if [rec["length"] for rec in side["episodes"]] != lengths or not set(side["extras"]) <= set(meta.features):
        return None
    return side


def _episode_meta(side: Mapping[str, Any] | None, meta: Any, episode: int, cols: Mapping[str, Any], task: str,
                  root: Path, forced: bool) -> EpisodeMeta:
    source = {"format": "lerobot", "dataset": str(root), "repo_id": meta.repo_id, "episode_index": episode,
              "lerobot_tasks": list(meta.episodes[episode]["tasks"]),
              "force": "measured" if forced else "absent (wrench and desired force are zeros)"}
    if side:
        rec = side["episodes"][episode]
        return EpisodeMeta(seed=rec["seed"], success=rec["success"], task=task, rate_hz=float(meta.fps),
                           params=rec["params"], info=rec["info"])
    success = bool(np.asarray(cols["next.success"])[-1]) if "next.success" in cols else True
    return EpisodeMeta(seed=episode, success=success, task=task, rate_hz=float(meta.fps), info={"source": source})


def _store_task(meta: Any, side: Mapping[str, Any] | None, task: str | None, root: Path) -> str:
    if task:
        return task
    if side:
        return side["store_task"]
    names = list(meta.tasks.index)
    if len(names) != 1:
        raise UserError(f"{root} holds {len(names)} tasks ({names[:3]}...); a store holds one: pass task=NAME")
    return str(names[0])


def _cameras(feats: Mapping[str, Any], camera_map: Mapping[str, str] | None) -> dict[str, str]:
    """``{store image key: LeRobot feature}``; ``camera_map`` maps our cameras (global, palm) to its features."""
    wanted = {keys.CAMERA_KEYS[cam]: feature for cam, feature in (camera_map or {}).items()}
    for key, feature in CAMERA_FEATURES.items():
        wanted.setdefault(key, feature)
    for cam, feature in (camera_map or {}).items():
        if cam not in keys.CAMERA_KEYS or feature not in feats:
            raise UserError(f"camera_map {cam!r}: {feature!r} -- cameras are {list(keys.CAMERA_KEYS)}, image "
                            f"features {[f for f, ft in feats.items() if ft['dtype'] in ('video', 'image')]}")
    return {key: feature for key, feature in wanted.items() if feature in feats}


def import_lerobot(dataset_dir: str | os.PathLike, store_dir: str | os.PathLike, *, task: str | None = None,
                   require_force: bool = True, camera_map: Mapping[str, str] | None = None,
                   repo_id: str | None = None) -> EpisodeStore:
    """Read the local LeRobotDataset (v3.0) at ``dataset_dir`` into a new episode store at ``store_dir``.

    Needs ``observation.state`` (25: pos m, rotation6d, 16 LEAP joints rad; picked by the per-dimension names
    :data:`STATE_NAMES` when listed, else by position), ``action`` (28, :data:`ACTION_NAMES`) and
    ``observation.wrench`` (6: force N, torque N*m, world, BY the environment ON the hand). A missing one is a
    one-line :class:`UserError` naming it. ``require_force=False`` imports a force-blind dataset for DP/CP:
    wrench (and, for a 25-wide action, the desired force) become zeros and each episode's ``info.source.force``
    says so. Images: ``observation.images.global`` / ``.palm``, or other cameras via ``camera_map``
    (``{"global": "observation.images.top"}``); ``observation.environment_state`` becomes ``keys.OBJECT_STATE``.
    A dataset admitdiff wrote (``meta/admitdiff.json``) is restored exactly: keys, dtypes, episode metadata.
    task: the store's task (default: the sidecar's, or the dataset's single task string). The store's rate is
    the dataset's fps. Built in a temporary sibling and renamed, with its normalisation stats.
    """
    lr = _library()
    root, store_dir = Path(dataset_dir), Path(store_dir)
    meta = _open_meta(lr, root, repo_id or f"local/{root.name}")
    feats, side = meta.features, _read_sidecar(root, meta)
    _check_features(feats, root, require_force)
    if store_dir.exists():
        raise UserError(f"{store_dir} already exists; import into a new folder")
    task_name = _store_task(meta, side, task, root)
    cameras = _cameras(feats, camera_map)
    tmp = store_dir.with_name(f".{store_dir.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        store = EpisodeStore.create(tmp, task_name, rate_hz=float(meta.fps))
        for episode in range(meta.total_episodes):
            cols = _columns(meta, root, episode)
            td = _episode_td(cols, feats, _images(meta, root, cols, episode, cameras), side, require_force)
            store.append_episode(td, _episode_meta(side, meta, episode, cols, task_name, root, WRENCH in feats),
                                 allow_duplicate_seed=True)
        store_dir.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, store_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    store = EpisodeStore.open(store_dir)
    if store.episode_indices(True):
        compute_stats(store)
    return store

