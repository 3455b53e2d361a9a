"""The README's main command in its smoke preset: the whole pipeline (collect, train 5 runs, evaluate the
paper's 4 methods, report) end to end on a tiny budget. Slow (about a minute or two); CI runs it."""

import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.mujoco]


def test_demo_smoke_runs_the_whole_pipeline(tmp_path):
    out = tmp_path / "smoke"
    res = subprocess.run([sys.executable, "-m", "admitdiff.cli", "demo", "--preset", "smoke", "--out", str(out)],
                         capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stderr[-4000:]
    assert "## Success rate" in res.stdout and "AdmitDiff (ours)" in res.stdout
    for method in ("dp", "cp", "admitdiff_wo_fc", "admitdiff"):
        summary = json.loads((out / "results" / f"drawer_{method}" / "summary.json").read_text())
        assert summary["trials"] == 2 and summary["method"] == method
    for run in ("admitdiff_teacher", "admitdiff_student", "dp", "cp_teacher", "cp_student"):
        assert (out / "runs" / "drawer" / run / "export" / "model.safetensors").is_file()
    # DP is evaluated with the study's sampler, DDIM with 16 steps, on the network trained as DDPM
    dp_meta = json.loads((out / "results" / "drawer_dp" / "meta.json").read_text())
    assert dp_meta["sampler"]["kind"] == "ddpm" and dp_meta["sampler"]["num_steps"] == 16
    assert dp_meta["sampler"]["ddpm"]["inference"] == "ddim"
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
    repro = subprocess.run([sys.executable, "tools/reproduce.py", "--preset", "smoke", "--tasks", "drawer", "--out",
                            str(out), "--stages", "eval", "--results-md", str(md)],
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

    pub = md.parent / "results" / "smoke"
    assert sorted(p.name for p in pub.iterdir()) == [f"drawer_{m}" for m in ("admitdiff", "admitdiff_wo_fc", "cp", "dp")]
    assert published.blocks(md) == ["results/smoke"] and published.check(md) == []


def test_reproduce_vision_smoke_trains_and_evaluates_on_camera_images(tmp_path):
    """``tools/reproduce.py --vision``: demonstrations with images, policies with ResNet-18 camera encoders,
    evaluation rendering the cameras; a low-dimensional store in the same folder is refused, by name."""
    from pathlib import Path

    repo = Path(__file__).parents[1]
    out, md = tmp_path / "vision", tmp_path / "results_vision.md"
    cmd = [sys.executable, "tools/reproduce.py", "--preset", "smoke", "--vision", "--tasks", "drawer", "--out", str(out),
           "--results-md", str(md)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, cwd=repo)
    assert res.returncode == 0, res.stderr[-4000:]
    cfg = json.loads((out / "runs" / "drawer" / "admitdiff_student" / "export" / "config.json").read_text())
    assert cfg["policy_config"]["cameras"] and "image_global" in cfg["obs_spec"] and "object_state" not in cfg["obs_spec"]
    for method in ("dp", "cp", "admitdiff_wo_fc", "admitdiff"):
        assert json.loads((out / "results" / f"drawer_{method}" / "summary.json").read_text())["trials"] == 2
    assert "## Success rate" in md.read_text()
    low = tmp_path / "low"
    subprocess.run([sys.executable, "-m", "admitdiff.cli", "collect", "--task", "drawer", "--episodes", "1", "--out",
                    str(low / "data" / "drawer")], capture_output=True, text=True, timeout=600, check=True)
    bad = subprocess.run(cmd[:-4] + ["--out", str(low), "--results-md", str(md)], capture_output=True, text=True,
                         timeout=600, cwd=repo)
    assert bad.returncode != 0 and "has no ['image_global'] images" in bad.stderr
