"""Exports that cannot load wrong (admitdiff.training.export): a SHA-256 manifest over every exported file,
verified on load; parse errors, config/weights and stats/normaliser disagreements refused; each refusal a one-line
UserError that names the file."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from admitdiff.errors import UserError
from admitdiff.models import AdmitDiffPolicy, PolicyConfig
from admitdiff.training import export as ex
from admitdiff.training.modules import load_teacher
from training_helpers import make_store, tiny_config


@pytest.fixture(scope="module")
def stats(tmp_path_factory):
    from admitdiff.data import load_stats

    root = tmp_path_factory.mktemp("store") / "drawer"
    make_store(root, n_episodes=3, n_steps=24)
    return load_stats(root)


@pytest.fixture()
def exported(stats, tmp_path) -> Path:
    torch.manual_seed(0)
    policy = AdmitDiffPolicy(tiny_config(sampler="teacher"))
    policy.set_stats(stats)
    return ex.export_policy(policy, stats, tmp_path / "export")


def _loads(export_dir: Path) -> None:
    """Everything that reads an export: the evaluation's config read + load, the student's teacher load."""
    ex.read_export_config(export_dir)
    ex.load_export_stats(export_dir)
    ex.load_policy(export_dir)
    load_teacher(export_dir)


def _refused(export_dir: Path, *needles: str) -> str:
    with pytest.raises(UserError) as err:
        _loads(export_dir)
    msg = str(err.value)
    assert "\n" not in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)
    return msg


def _reseal(export_dir: Path) -> None:
    """Rewrite the manifest over the files as they are now: what a buggy exporter could have written."""
    files = {name: (export_dir / name).read_bytes() for name in ex.EXPORTED_FILES}
    (export_dir / ex.MANIFEST_FILE).write_bytes(ex._manifest_bytes(files))


def test_export_lists_every_file_with_its_sha256_and_loads(exported):
    assert sorted(p.name for p in exported.iterdir()) == sorted([*ex.EXPORTED_FILES, ex.MANIFEST_FILE])
    manifest = json.loads((exported / ex.MANIFEST_FILE).read_text())
    for name in ex.EXPORTED_FILES:
        data = (exported / name).read_bytes()
        assert manifest["files"][name] == {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    assert ex.is_exported(exported)
    _loads(exported)


@pytest.mark.parametrize("name", [*ex.EXPORTED_FILES, ex.MANIFEST_FILE])
def test_one_flipped_byte_anywhere_is_refused_naming_the_file(exported, name):
    path = exported / name
    original = path.read_bytes()
    for pos in (0, 1, 7, 8, len(original) // 2, len(original) - 1):   # 0-7: a safetensors header's length
        for flip in (0x01, 0x80):
            data = bytearray(original)
            data[pos] ^= flip
            path.write_bytes(bytes(data))
            msg = _refused(exported, name)
            if name != ex.MANIFEST_FILE:   # a data file: both hashes in the message
                assert hashlib.sha256(bytes(data)).hexdigest() in msg and hashlib.sha256(original).hexdigest() in msg
    path.write_bytes(original)
    _loads(exported)


def test_an_edited_config_value_is_refused_with_both_hashes(exported):
    path = exported / ex.CONFIG_FILE
    meta = json.loads(path.read_text())
    expected = hashlib.sha256(path.read_bytes()).hexdigest()
    meta["policy_config"]["edm"]["num_steps"] = 7        # the example: the number of sampling steps
    path.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    _refused(exported, str(path), expected, hashlib.sha256(path.read_bytes()).hexdigest())


def test_truncated_or_missing_files_are_refused(exported):
    model = exported / ex.MODEL_FILE
    model.write_bytes(model.read_bytes()[:100])
    _refused(exported, str(model))
    model.unlink()
    _refused(exported, str(model), "missing")


def test_parse_errors_name_the_file(exported):
    (exported / ex.MODEL_FILE).write_bytes(b"\xff" * 64)          # no safetensors header
    _reseal(exported)
    _refused(exported, str(exported / ex.MODEL_FILE), "safetensors")
    (exported / ex.CONFIG_FILE).write_text('{"format": "admitdiff-policy", ')   # cut JSON
    _reseal(exported)
    _refused(exported, str(exported / ex.CONFIG_FILE), "JSON")
    (exported / ex.MANIFEST_FILE).write_text("{")
    _refused(exported, str(exported / ex.MANIFEST_FILE), "JSON")


def _rewrite_config(export_dir: Path, **policy_changes) -> None:
    """config.json for another policy config (summary fields consistent with it), manifest resealed."""
    path = export_dir / ex.CONFIG_FILE
    meta = json.loads(path.read_text())
    cfg = PolicyConfig.from_dict({**meta["policy_config"], **policy_changes})
    meta.update(policy_config=cfg.to_dict(), obs_spec={k: list(v) for k, v in cfg.obs_spec().items()})
    path.write_bytes(ex._canonical_json(meta))
    _reseal(export_dir)


def test_weights_that_do_not_fit_the_config_are_refused(exported):
    base = json.loads((exported / ex.CONFIG_FILE).read_text())["policy_config"]
    _rewrite_config(exported, unet={**base["unet"], "down_dims": [32, 64]})                  # shapes
    _refused(exported, str(exported / ex.MODEL_FILE), "do not fit", "unet")
    _rewrite_config(exported, unet=base["unet"], object_state_dim=2)                       # normaliser keys
    _refused(exported, str(exported / ex.MODEL_FILE), "missing normalizer.ranges.object_state")


def test_stats_that_disagree_with_the_normaliser_are_refused(exported):
    other = {k: v * 2 + 1 for k, v in st_load((exported / ex.STATS_FILE).read_bytes()).items()}
    (exported / ex.STATS_FILE).write_bytes(st_save(other))
    _reseal(exported)
    _refused(exported, str(exported / ex.STATS_FILE), "normaliser")


def test_config_summary_that_contradicts_its_policy_config_is_refused(exported):
    path = exported / ex.CONFIG_FILE
    meta = json.loads(path.read_text())
    meta["sampler"] = "student"
    path.write_bytes(ex._canonical_json(meta))
    _reseal(exported)
    _refused(exported, str(path), "sampler='student'")


def test_an_export_without_a_manifest_is_refused_with_the_way_out(exported):
    """Exports written before the manifest existed: nothing vouches for their files, so they are refused
    (not loaded with a warning) with the command that re-exports them."""
    (exported / ex.MANIFEST_FILE).unlink()
    assert not ex.is_exported(exported)
    _refused(exported, str(exported), "re-export", "--ckpt_path")
    for name in ex.EXPORTED_FILES:
        (exported / name).unlink()
    _refused(exported, str(exported), "no exported policy")
