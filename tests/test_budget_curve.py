"""The budget curve (issue 18 item 6): teachers keep a checkpoint every N steps, a student is distilled from each
and evaluated like the final cell, and the table and plot of success against teacher steps come from the cells'
files. End to end on a tiny study (real collection, Lightning fits, MuJoCo evaluation), and the table on a
hand-built folder with hand-computed Wilson intervals."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import pytest
import torch

from admitdiff import pipeline
from admitdiff.evaluation import published
from admitdiff.evaluation.report import curve_table, find_runs, plot_budget_curve
from admitdiff.evaluation.results import atomic_write_json, write_episodes_csv

pytestmark = pytest.mark.mujoco


def test_curve_steps_are_the_kept_checkpoints_below_the_final_budget():
    long = pipeline.PRESETS["long"]
    assert pipeline.curve_steps(long, "admitdiff") == [2000, 4000] == pipeline.curve_steps(long, "cp")
    assert pipeline.curve_steps(pipeline.PRESETS["study"], "admitdiff") == []       # nothing kept: no curve
    odd = dataclasses.replace(long, keep_teacher_every=2500)
    assert pipeline.curve_steps(odd, "cp") == [2500, 5000]
    with pytest.raises(ValueError, match="keep_teacher_every"):
        dataclasses.replace(long, keep_teacher_every=0)


@pytest.fixture(scope="module")
def tiny_curve_study(tmp_path_factory):
    """A study of one task and one method: teacher 4 steps keeping step 2, students 2 steps, 2 trials."""
    root = tmp_path_factory.mktemp("curve")
    smoke = pipeline.PRESETS["smoke"]
    preset = dataclasses.replace(smoke, keep_teacher_every=2, execute_points=None, ensemble=None,
                                 steps={**smoke.steps, "admitdiff_teacher": 4, "admitdiff_student": 2})
    res = pipeline.run_study(["drawer"], preset, root=root, methods=("admitdiff",), quiet=True, log=lambda *a: None)
    return root, preset, res


def test_curve_distils_a_student_from_the_kept_checkpoint_and_evaluates_it(tiny_curve_study):
    root, preset, res = tiny_curve_study
    runs = root / "runs" / "drawer"
    kept = runs / "admitdiff_teacher" / "checkpoints" / "step=2.ckpt"
    # the teacher kept step 2 and step 4 besides its resume point, and they hold different weights
    ck2 = torch.load(kept, map_location="cpu", weights_only=True)
    ck4 = torch.load(kept.with_name("step=4.ckpt"), map_location="cpu", weights_only=True)
    assert (ck2["global_step"], ck4["global_step"]) == (2, 4)
    w = next(k for k in ck2["state_dict"] if k.startswith("teacher_ema.") and k.endswith("weight"))
    assert not torch.equal(ck2["state_dict"][w], ck4["state_dict"][w])
    # exports say what made them: the final student's teacher trained 4 steps, the curve's student 2
    final = json.loads((runs / "admitdiff_student" / "export" / "config.json").read_text())["training"]
    assert final == {"steps": 2, "teacher": str(runs / "admitdiff_teacher" / "export"), "teacher_steps": 4}
    assert json.loads((runs / "admitdiff_teacher" / "export" / "config.json").read_text())["training"] == {"steps": 4}
    curve_student = json.loads((runs / "admitdiff_student_teacher2" / "export" / "config.json").read_text())
    assert curve_student["training"] == {"steps": 2, "teacher": str(kept), "teacher_steps": 2}
    # the curve's cells: the step-2 student evaluated on the final cell's seeds, and the final cell copied
    curve = Path(res["curve"])
    assert curve == root / "results_curve"
    assert sorted(p.name for p in curve.iterdir()) == ["drawer_admitdiff_teacher2", "drawer_admitdiff_teacher4"]
    main = root / "results" / "drawer_admitdiff"
    assert (curve / "drawer_admitdiff_teacher4" / "episodes.csv").read_bytes() == (main / "episodes.csv").read_bytes()
    seeds = lambda p: [r["seed"] for r in csv.DictReader(open(p / "episodes.csv"))]  # noqa: E731
    assert seeds(curve / "drawer_admitdiff_teacher2") == seeds(main)
    meta = json.loads((curve / "drawer_admitdiff_teacher2" / "meta.json").read_text())
    assert meta["policy"] == str((runs / "admitdiff_student_teacher2" / "export").resolve())
    assert meta["mode"] == "admittance" and meta["trials"] == preset.trials
    table = curve_table(*find_runs([curve]))
    assert "| Task | Method | 2 teacher steps | 4 teacher steps |" in table
    assert "| Dragging | AdmitDiff (ours) |" in table and "Missing" not in table
    # nothing left to do on a rerun: every curve stage is found complete
    assert pipeline._pending(["drawer"], preset, root, root / "results", pipeline.STAGES, ("admitdiff",)) == []


def _cell(root: Path, name: str, task: str, method: str, successes: list[int], seeds: list[int],
          training: dict | None) -> None:
    rows = [dict(seed=s, success=bool(ok), duration_s=5.0, contact_fraction=0.5, force_mean_n=5.0, force_std_n=1.0,
                 force_peak_n=9.0, tracking_rmse_n=1.0, jerk_rms=1.0, latency_ms_p50=1.0, steady_rmse_n=0.5,
                 steady_fraction=0.3, chatter_n2=0.1, force_limit_hits=0, handover_pd_m=0.002, inside_pd_m=0.001,
                 handover_fd_n=0.1, inside_fd_n=0.1, task_progress=0.1, outcome="success" if ok else "time-out")
            for s, ok in zip(seeds, successes)]
    write_episodes_csv(root / name / "episodes.csv", rows)
    cfg = {"training": training} if training is not None else {}
    atomic_write_json(root / name / "meta.json", {"task": task, "method": method, "mode": "admittance", "split": "test",
                                                  "seed": 0, "trials": len(seeds), "policy_config": cfg})


def test_curve_table_from_hand_built_cells(tmp_path):
    seeds = list(range(1, 21, 2))                       # 10 odd world seeds, the same in every cell
    t = lambda n: {"steps": 400, "teacher": "x", "teacher_steps": n}  # noqa: E731
    _cell(tmp_path, "door_admitdiff_teacher2000", "door", "admitdiff", [1] * 3 + [0] * 7, seeds, t(2000))
    _cell(tmp_path, "door_admitdiff_teacher6000", "door", "admitdiff", [1] * 10, seeds, t(6000))
    _cell(tmp_path, "door_cp_teacher2000", "door", "cp", [0] * 10, seeds, t(2000))
    table = curve_table(*find_runs([tmp_path]))
    # Wilson 95 %: 3/10 -> [0.108, 0.603], 10/10 -> [0.722, 1], 0/10 -> [0, 0.278] (hand-computed, z = 1.96)
    assert "| DoorOpening | Consistency policy | 0% [0, 28] (n=10) | – |" in table
    assert "| DoorOpening | AdmitDiff (ours) | 30% [11, 60] (n=10) | 100% [72, 100] (n=10) |" in table
    assert table.index("Consistency policy") < table.index("AdmitDiff (ours)")     # the paper's method order
    assert "every method of a task ran the same world seeds" in table
    png = plot_budget_curve(find_runs([tmp_path])[0], tmp_path)
    assert png is not None and png.stat().st_size > 1000
    # a cell without a training record is named, not silently put at some step; other seeds are flagged
    _cell(tmp_path, "door_cp_teacher4000", "door", "cp", [1] * 10, seeds, None)
    _cell(tmp_path, "door_cp_teacher6000", "door", "cp", [1] * 10, [s + 100 for s in seeds], t(6000))
    table = curve_table(*find_runs([tmp_path]))
    assert "door_cp_teacher4000: no teacher steps recorded" in table
    assert "NOT every method of a task ran the same world seeds" in table


def test_curve_block_regenerates_and_catches_an_edit(tmp_path):
    seeds = [1, 3, 5, 7]
    _cell(tmp_path / "results" / "x_curve", "drawer_admitdiff_teacher2000", "drawer", "admitdiff", [1, 1, 0, 0], seeds,
          {"steps": 400, "teacher": "x", "teacher_steps": 2000})
    md = tmp_path / "r.md"
    md.write_text("intro\n" + published.block(tmp_path, "results/x_curve", level=3, kind="curve") + "\n")
    assert "50% [15, 85] (n=4)" in md.read_text() and published.check(md) == []    # 2/4: Wilson [0.150, 0.850]
    md.write_text(md.read_text().replace("50% [15, 85]", "75% [30, 95]"))
    assert len(published.check(md)) == 1
