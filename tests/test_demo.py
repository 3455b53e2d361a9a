"""The README's main command in its smoke preset: the whole pipeline (collect, train 5 runs, evaluate the
paper's 4 methods, report) end to end on a tiny budget. Slow (about a minute or two); CI runs it."""

import json
import subprocess
import sys

import pytest
import torch

pytestmark = [pytest.mark.slow, pytest.mark.mujoco]


def test_demo_smoke_runs_the_whole_pipeline(tmp_path):
    out = tmp_path / "smoke"
    # two stages side by side, as the demo preset runs them (admitdiff.schedule; smoke's own default is 1)
    res = subprocess.run([sys.executable, "-m", "admitdiff.cli", "demo", "--preset", "smoke", "--lanes", "2",
                          "--out", str(out)], capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stderr[-4000:]
    lines = res.stdout.splitlines()
    start_at = {text.split(": stage ")[0]: k for k, text in enumerate(lines) if ": stage " in text}
    end_at = {text.split(": done in ")[0]: k for k, text in enumerate(lines) if ": done in " in text}
    assert len(start_at) == 10 and set(start_at) == set(end_at), lines
    assert any(start_at[a] < start_at[b] < end_at[a] for a in start_at for b in start_at if a != b)  # overlapped
    label = {name: next(k for k in start_at if k.startswith(f"[drawer] {name}")) for name in (
        "collecting", "training admitdiff_teacher", "training admitdiff_student", "training cp_teacher",
        "training cp_student", "training dp", "evaluating dp", "evaluating cp", "evaluating admitdiff ")}
    for need, then in (("collecting", "training dp"), ("training admitdiff_teacher", "training admitdiff_student"),
                       ("training cp_teacher", "training cp_student"), ("training dp", "evaluating dp"),
                       ("training cp_student", "evaluating cp"), ("training admitdiff_student", "evaluating admitdiff ")):
        assert end_at[label[need]] < start_at[label[then]], (need, then, lines)
    assert "## Success rate" in res.stdout and "AdmitDiff (ours)" in res.stdout
    for method in ("dp", "cp", "admitdiff_wo_fc", "admitdiff"):
        summary = json.loads((out / "results" / f"drawer_{method}" / "summary.json").read_text())
        assert summary["trials"] == 2 and summary["method"] == method
    # the visuomotor setting (the default): every run observes the drawer's global camera and the proprioception
    # (AdmitDiff also the wrench), no object state; its image encoder carries the store's channel stats
    from safetensors.torch import load_file

    from admitdiff.data.stats import load_stats

    stats = load_stats(out / "data" / "drawer")
    for run in ("admitdiff_teacher", "admitdiff_student", "dp", "cp_teacher", "cp_student"):
        export = out / "runs" / "drawer" / run / "export"
        cfg = json.loads((export / "config.json").read_text())
        want = {"image_global", "ee_pos", "ee_rot6d", "fingers"} | ({"wrench"} if run.startswith("admitdiff") else set())
        assert set(cfg["obs_spec"]) == want and cfg["policy_config"]["cameras"] == ["global"], (run, cfg["obs_spec"])
        weights = load_file(export / "model.safetensors")
        for s in ("mean", "std"):
            name = next(k for k in weights if k.endswith(f"images.image_global.image_{s}"))
            assert torch.allclose(weights[name], stats[f"image_global.{s}"].clamp(min=1 / 255)), (run, s)
    # DP is evaluated with the study's sampler, the 100-step ancestral DDPM it was trained for
    dp_meta = json.loads((out / "results" / "drawer_dp" / "meta.json").read_text())
    assert dp_meta["sampler"]["kind"] == "ddpm" and dp_meta["sampler"]["num_steps"] == 100
    assert dp_meta["sampler"]["ddpm"]["inference"] == "ancestral"
    # ... on its own worker count (Preset.dp_workers: smoke's 2), every other cell on the preset's 1; the same
    # world seeds whatever the count
    assert dp_meta["workers"] == dp_meta["policy_batch"] == 2
    for method in ("cp", "admitdiff_wo_fc", "admitdiff"):
        meta = json.loads((out / "results" / f"drawer_{method}" / "meta.json").read_text())
        assert meta["workers"] == 1 and meta["episode_seeds"] == dp_meta["episode_seeds"]
    assert json.loads((out / "results" / "drawer_cp" / "meta.json").read_text())["sampler"]["num_steps"] is None
    # every method executes its chunks alike: 3 points each, ACT's temporal ensembling (Preset.execute_points)
    for method in ("dp", "cp", "admitdiff_wo_fc", "admitdiff"):
        ex = json.loads((out / "results" / f"drawer_{method}" / "meta.json").read_text())["execution"]
        assert ex["execute_points"] == 3 and ex["ensemble"] == 0.01 and ex["export_action_horizon"] == 8
    report = (out / "results" / "report" / "report.md").read_text()
    assert "contact_force_boxplot.png" in report and (out / "results" / "report" / "contact_force_boxplot.png").is_file()
    assert list((out / "results" / "drawer_admitdiff" / "videos").glob("*.mp4"))
    # a rerun resumes: every stage is found done and skipped
    again = subprocess.run([sys.executable, "-m", "admitdiff.cli", "demo", "--preset", "smoke", "--out", str(out)],
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "training" not in again.stdout and "evaluating" not in again.stdout
    # tools/reproduce.py on the same folder, evaluation stage only: it redoes just the removed cell and writes
    # a results file whose plot and video links resolve next to it
    import re
    import shutil
    from pathlib import Path

    shutil.rmtree(out / "results" / "drawer_admitdiff")
    md = tmp_path / "docs" / "results.md"
    repro = subprocess.run([sys.executable, "tools/reproduce.py", "--preset", "smoke", "--vision", "--tasks", "drawer",
                            "--out", str(out), "--stages", "eval", "--results-md", str(md)],
                           capture_output=True, text=True, timeout=600, cwd=Path(__file__).parents[1])
    assert repro.returncode == 0, repro.stderr[-4000:]
    assert "evaluating admitdiff " in repro.stdout and "evaluating dp" not in repro.stdout
    assert "training" not in repro.stdout
    text = md.read_text()
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert any(v.endswith(".mp4") for v in links) and any(p.endswith(".png") for p in links)
    assert all((md.parent / link).is_file() for link in links)
    assert json.loads((out / "results" / "drawer_admitdiff" / "summary.json").read_text())["trials"] == 2
    # every cell's per-episode files are published next to the results file, and its tables are a generated
    # block of them that the check recomputes
    from admitdiff.evaluation import published

    pub = md.parent / "results" / "smoke_vision"
    assert sorted(p.name for p in pub.iterdir()) == [f"drawer_{m}" for m in ("admitdiff", "admitdiff_wo_fc", "cp", "dp")]
    assert published.blocks(md) == ["results/smoke_vision"] and published.check(md) == []


def test_demo_lowdim_smoke_observes_object_state_and_a_vision_study_refuses_its_store(tmp_path):
    """``admitdiff demo --obs lowdim``: the cheaper setting, the simulator's object state instead of images; a
    vision demo pointed at its folder is refused, naming the missing images."""
    out = tmp_path / "low"
    cmd = [sys.executable, "-m", "admitdiff.cli", "demo", "--preset", "smoke", "--out", str(out)]
    res = subprocess.run(cmd + ["--obs", "lowdim"], capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stderr[-4000:]
    assert "observations lowdim" in res.stdout
    cfg = json.loads((out / "runs" / "drawer" / "admitdiff_student" / "export" / "config.json").read_text())
    assert cfg["policy_config"]["cameras"] == [] and "object_state" in cfg["obs_spec"]
    assert not any(k.startswith("image_") for k in cfg["obs_spec"])
    for method in ("dp", "cp", "admitdiff_wo_fc", "admitdiff"):
        assert json.loads((out / "results" / f"drawer_{method}" / "summary.json").read_text())["trials"] == 2
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "has no ['image_global'] images" in bad.stderr
    assert "--obs lowdim" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
