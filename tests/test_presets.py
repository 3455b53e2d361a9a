"""A preset's per-task execution (issue 23: the drawer's, chosen on development seeds): which method's cell gets
which option, the check that a finished cell ran what the preset runs, and end to end on a tiny study (real
collection, Lightning fits, MuJoCo evaluation): the cells record the execution that ran, and a cell that ran
another one is moved aside, not overwritten."""

from __future__ import annotations

import dataclasses
import json

import pytest

from admitdiff import pipeline
from admitdiff.evaluation.policy_module import ChunkOptions
from admitdiff.presets import DRAWER_EXECUTION, PRESETS

SOFT_YZ = {"stiffness": [3000.0, 100.0, 100.0], "damping": [550.0, 100.0, 100.0], "feedforward_cutoff_hz": 1.0}


def test_the_drawer_execution_reaches_each_method_as_documented():
    demo = PRESETS["demo"]
    adm, adm_over = demo.execution_for("drawer", "admitdiff")
    wo, wo_over = demo.execution_for("drawer", "admitdiff_wo_fc")
    cp, cp_over = demo.execution_for("drawer", "cp")
    dp, dp_over = demo.execution_for("drawer", "dp")
    # the students all average 64 samples with tapered ensembling on the preset's 3 points, m = 0.01
    for o in (adm, wo, cp):
        assert (o.execute_points, o.ensemble, o.ensemble_taper, o.samples_per_chunk) == (3, 0.01, True, 64)
    # DP: the taper, one sample (its 100-step sampler 64 times is not what the CPU presets can pay)
    assert (dp.execute_points, dp.ensemble, dp.ensemble_taper, dp.samples_per_chunk) == (3, 0.01, True, 1)
    # the soft y/z arm and the feed-forward low-pass: admittance mode only
    assert adm_over == SOFT_YZ and wo_over == cp_over == dp_over == {}
    # other tasks and the paper's preset: every option off but the preset's own
    door, door_over = demo.execution_for("door", "admitdiff")
    assert door == ChunkOptions(execute_points=3, ensemble=0.01) and door_over == {}
    full, full_over = PRESETS["full"].execution_for("drawer", "admitdiff")
    assert full == ChunkOptions() and full_over == {}
    # the study and long presets are the demo's on 50 demonstrations, with the same execution
    assert PRESETS["demo"].episodes == PRESETS["study"].episodes == 50
    assert PRESETS["long"].execution_for("drawer", "admitdiff") == (adm, SOFT_YZ)


def test_a_bad_task_execution_names_the_field():
    with pytest.raises(ValueError, match="unknown task 'drawr'"):
        dataclasses.replace(PRESETS["smoke"], task_execution={"drawr": {}})
    with pytest.raises(ValueError, match="must be a dict"):
        dataclasses.replace(PRESETS["smoke"], task_execution={"drawer": {"admittance": 3}})
    bad = dataclasses.replace(PRESETS["smoke"], task_execution={"drawer": {"samples": 64,
                                                                          "admittance": {"stifness": 1.0}}})
    with pytest.raises(ValueError, match=r"\['samples', 'stifness'\]"):
        bad.execution_for("drawer", "cp")


def test_lanes_are_a_whole_number_the_demo_runs_two_and_the_published_studies_one():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="lanes"):
            dataclasses.replace(PRESETS["smoke"], lanes=bad)
    assert PRESETS["demo"].lanes == 2
    assert PRESETS["study"].lanes == PRESETS["long"].lanes == PRESETS["full"].lanes == 1


def _write_cell(cell, trials=2, split="dev", execution=None, overrides=None):
    cell.mkdir(parents=True, exist_ok=True)
    (cell / "summary.json").write_text(json.dumps({"trials": trials}))
    meta = {"split": split}
    if execution is not None:
        meta["execution"] = execution
    if overrides is not None:
        meta["admittance_overrides"] = overrides
    (cell / "meta.json").write_text(json.dumps(meta))


def test_a_finished_cell_counts_only_if_it_ran_the_presets_execution(tmp_path):
    want = PRESETS["demo"].execution_for("drawer", "admitdiff")
    ran = {"execute_points": 3, "export_action_horizon": 8, "blend_points": 0, "ensemble": 0.01,
           "ensemble_taper": True, "samples_per_chunk": 64}
    # as `admitdiff eval --samples 64 --ensemble-taper --admittance stiffness=[3000,100,100] ...` records it
    as_cli = {"stiffness": [3000, 100, 100], "damping": [550, 100, 100], "feedforward_cutoff_hz": 1}
    _write_cell(tmp_path / "a", execution=ran, overrides=as_cli)
    assert pipeline.cell_mismatch(tmp_path / "a", 2, "dev", want) is None
    assert pipeline.cell_mismatch(tmp_path / "a", 3, "dev", want) == "2 of 3 trials"
    assert pipeline.cell_mismatch(tmp_path / "a", 2, "test", want) == "the dev split, not test"
    # the presets' execution before issue 23's drawer setting: no samples, no taper, no overrides
    old = {"execute_points": 3, "export_action_horizon": 8, "blend_points": 0, "ensemble": 0.01}
    _write_cell(tmp_path / "b", execution=old, overrides={})
    why = pipeline.cell_mismatch(tmp_path / "b", 2, "dev", want)
    assert why.startswith("execution {") and "samples_per_chunk" in why
    assert pipeline.cell_mismatch(tmp_path / "b", 2, "dev", PRESETS["demo"].execution_for("door", "dp")) is None
    _write_cell(tmp_path / "c", execution=ran, overrides={})          # right sampling, the task's own gains
    assert pipeline.cell_mismatch(tmp_path / "c", 2, "dev", want).startswith("admittance overrides {}")
    _write_cell(tmp_path / "d")                                        # before the execution was recorded
    assert pipeline.cell_mismatch(tmp_path / "d", 2, "dev", want).startswith("execution {}")
    assert pipeline.cell_mismatch(tmp_path / "d", 2, "dev") is None    # not asked: trials and split only
    assert pipeline.cell_mismatch(tmp_path / "e", 2, "dev", want) == "no results"


def test_set_aside_keeps_every_earlier_cell_beside_the_results(tmp_path):
    res = tmp_path / "results"
    for k in range(3):
        _write_cell(res / "drawer_cp", trials=k + 1)
        moved = pipeline.set_aside(res / "drawer_cp")
        assert moved == tmp_path / "results_earlier" / ("drawer_cp" if k == 0 else f"drawer_cp-{k + 1}")
        assert json.loads((moved / "summary.json").read_text()) == {"trials": k + 1}
    assert not (res / "drawer_cp").exists()


@pytest.mark.mujoco
@pytest.mark.slow
def test_a_study_runs_the_task_execution_and_sets_aside_a_cell_that_ran_another(tmp_path):
    """A tiny drawer study with the drawer's execution: the AdmitDiff cell runs the soft y/z gains and 64
    samples, w/o FC the samples and the task's gains, as meta.json records; the same study under a preset
    without it evaluates both again and keeps the earlier cells in results_earlier/."""
    smoke = PRESETS["smoke"]
    tuned = dataclasses.replace(smoke, task_execution={"drawer": DRAWER_EXECUTION}, trials=1)
    methods, logs = ("admitdiff_wo_fc", "admitdiff"), []
    pipeline.run_study(["drawer"], tuned, root=tmp_path, methods=methods, quiet=True, log=logs.append)
    meta = {m: json.loads((tmp_path / "results" / f"drawer_{m}" / "meta.json").read_text()) for m in methods}
    for m in methods:
        assert meta[m]["execution"]["samples_per_chunk"] == 64 and meta[m]["execution"]["ensemble_taper"] is True
    # the config that ran (conf/task/drawer.yaml: M 6, B 550, K 3000, no feed-forward filter) with the overrides
    adm = meta["admitdiff"]["admittance"]
    assert (adm["stiffness"], adm["damping"], adm["feedforward_cutoff_hz"]) == ([3000.0, 100.0, 100.0],
                                                                                [550.0, 100.0, 100.0], 1.0)
    assert adm["mass"] == 6.0 and meta["admitdiff_wo_fc"]["admittance_overrides"] == {}
    assert meta["admitdiff_wo_fc"]["admittance"]["stiffness"] == 3000.0
    assert pipeline._pending(["drawer"], tuned, tmp_path, tmp_path / "results", ("eval",), methods) == []
    plain = dataclasses.replace(tuned, task_execution={})
    assert len(pipeline._pending(["drawer"], plain, tmp_path, tmp_path / "results", ("eval",), methods)) == 2
    res = pipeline.run_study(["drawer"], plain, root=tmp_path, methods=methods, quiet=True, log=logs.append,
                             stages=("eval",))
    # this run timed its two cells; timings.json keeps the first run's stages beside them
    evals = {f"drawer/eval/{m}" for m in methods}
    assert set(res["timings"]) == evals and all(v > 0 for v in res["timings"].values())
    kept = json.loads((tmp_path / "timings.json").read_text())
    assert kept == res["all_timings"] and {"drawer/collect", "drawer/train/admitdiff_student"} | evals <= set(kept)
    earlier = tmp_path / "results_earlier"
    assert sorted(p.name for p in earlier.iterdir()) == ["drawer_admitdiff", "drawer_admitdiff_wo_fc"]
    assert json.loads((earlier / "drawer_admitdiff" / "meta.json").read_text()) == meta["admitdiff"]
    again = json.loads((tmp_path / "results" / "drawer_admitdiff" / "meta.json").read_text())
    assert "samples_per_chunk" not in again["execution"] and again["admittance_overrides"] == {}
    assert any("moved to" in line and "samples_per_chunk" in line for line in logs), logs


def test_a_cell_finished_since_the_plan_is_left_as_it_is(tmp_path):
    """The curve's evaluation stage reaches ``_evaluate_cell`` without the eval stage's own check: a cell that
    matches the preset (here: written by hand, no export exists) is kept in place, not set aside or rerun."""
    smoke = PRESETS["smoke"]
    options, _ = smoke.execution_for("drawer", "cp")
    ran = {"execute_points": options.execute_points, "export_action_horizon": 8, **options.module_kwargs()}
    cell, logs = tmp_path / "results_curve" / "drawer_cp_teacher2", []
    _write_cell(cell, trials=smoke.trials, execution=ran, overrides={})
    pipeline._evaluate_cell("drawer", "cp", tmp_path / "no_export", smoke, cell, True, "local", None, "dev",
                            logs.append)
    assert "complete already" in logs[-1] and (cell / "summary.json").is_file()
    assert not (tmp_path / "results_curve_earlier").exists()
