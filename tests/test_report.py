"""`admitdiff report` builds from a small results folder: every plot, the table, and what is missing."""

import math

import numpy as np

from admitdiff.evaluation.report import build_report
from admitdiff.evaluation.results import atomic_write_json, write_episodes_csv, write_traces


def _run(root, task, method, successes, trials, force_level, write_rows=None):
    rng = np.random.default_rng(0)
    rows = []
    for s in range(trials):
        rows.append(dict(seed=1000 + s, success=s < successes, duration_s=3.0, contact_fraction=0.5,
                         force_mean_n=force_level, force_std_n=1.0, force_peak_n=2 * force_level,
                         tracking_rmse_n=0.8, jerk_rms=1.0, latency_ms_p50=2.0, steady_rmse_n=0.5 + 0.1 * (s % 2),
                         chatter_n2=force_level / 2, force_limit_hits=8.0 if s % 4 == 0 else 0.0, handover_pd_m=0.004, inside_pd_m=0.001,
                         handover_fd_n=2.0, inside_fd_n=0.25))
        n = 400
        f = np.zeros((n, 3))
        f[100:, 0] = force_level + rng.normal(0, 0.3, n - 100)
        write_traces(root / "traces" / f"ep_{1000 + s}.npz", 0.002, force=f, force_d=np.full((n, 3), force_level),
                     pos=np.zeros((n, 3)), pos_d=np.zeros((n, 3)), pos_cmd=np.zeros((n, 3)))
    atomic_write_json(root / "meta.json", {"task": task, "method": method, "trials": trials})
    write_episodes_csv(root / "episodes.csv", rows[: write_rows or trials])


def test_report_builds_every_plot_and_flags_partial_results(tmp_path):
    res = tmp_path / "results"
    for task in ("drawer", "door"):
        _run(res / f"{task}_dp", task, "dp", 14, 20, 9.0)
        _run(res / f"{task}_cp", task, "cp", 15, 20, 8.0)
        _run(res / f"{task}_admitdiff", task, "admitdiff", 19, 20, 4.0)
    _run(res / "door_wo", "door", "admitdiff_wo_fc", 16, 20, 7.0, write_rows=12)  # partial
    (res / "broken").mkdir()
    atomic_write_json(res / "broken" / "meta.json", {"task": "wipe", "method": "dp"})  # no episodes.csv
    out = tmp_path / "report"
    path = build_report([res], out)
    text = path.read_text()
    for png in ("contact_force_boxplot.png", "drawer_force_tracking.png", "door_force_over_time.png"):
        assert (out / png).stat().st_size > 1000
        assert png in text
    # the cells themselves: 19/20 -> 95 % with Wilson's interval [75.1, 99.1] % (scipy's binomtest gives the same,
    # tests/test_metrics.py); constant per-episode forces -> a std of 0 across episodes, the median peak 2 x 4 N
    assert "| AdmitDiff (ours) | 95% [76, 99] (n=20) | 95% [76, 99] (n=20) |" in text
    assert "| AdmitDiff (ours) | 4.0 ± 0.0 (peak 8.0) | 4.0 ± 0.0 (peak 8.0) |" in text
    assert "Dragging" in text and "DoorOpening" in text
    assert "partial (12 of 20 episodes)" in text
    assert "episodes.csv: missing" in text
    # AdmitDiff 4 N vs the baselines' mean of 9 and 8 N -> 1 - 4/8.5 = 52.9 % reduction: meets the 40 % goal
    assert "52.9%" in text and "meets the 40% goal" in text
    # the tracking table: steady RMSE the mean of 0.5 and 0.6 N, chatter force_level / 2, the force limit acting
    # in every 4th episode (5 of 20) for 8 substeps (mean 2 per episode), steps in mm and N
    assert "| Dragging | AdmitDiff (ours) | 0.80 | 0.55 | 2.00 | 5/20, 2 | 4.00 / 1.00 | 2.00 / 0.25 |" in text
    assert "Steady pull per world axis" not in text     # no cell records the per-axis columns


def test_steady_axes_table_from_hand_numbers(tmp_path):
    """Per-axis steady-pull RMSE and bias: means over episodes (x: 0.4 and 0.6 -> 0.50; bias z -1.0 and -2.0 ->
    -1.50); a cell without the columns (DP, position mode: NaN) is left out."""
    res = tmp_path / "results"
    _run(res / "drawer_dp", "drawer", "dp", 5, 10, 9.0)
    _run(res / "drawer_admitdiff", "drawer", "admitdiff", 2, 2, 4.0)
    import csv

    rows = list(csv.DictReader(open(res / "drawer_admitdiff" / "episodes.csv")))
    for r, (rx, bz) in zip(rows, ((0.4, -1.0), (0.6, -2.0))):
        r.update(steady_rmse_x_n=rx, steady_rmse_y_n=0.25, steady_rmse_z_n=abs(bz), steady_bias_x_n=0.1,
                 steady_bias_y_n=0.0, steady_bias_z_n=bz)
    write_episodes_csv(res / "drawer_admitdiff" / "episodes.csv", rows)
    text = build_report([res], tmp_path / "rep").read_text()
    assert "| Dragging | AdmitDiff (ours) | 0.50 / 0.25 / 1.50 | +0.10 / +0.00 / -1.50 |" in text
    assert "| Dragging | Diffusion policy | " not in text.split("Steady pull per world axis")[1].split("##")[0]
    from admitdiff.evaluation.report import cells_table, find_runs

    cells = cells_table(*find_runs([res])).split("The steady pull per world axis")[1]   # the cells-block kind
    assert "| drawer_admitdiff | 0.50 / 0.25 / 1.50 | +0.10 / +0.00 / -1.50 |" in cells
    assert "| drawer_dp |" not in cells.split("Seeds:")[0]
    assert "finger step" not in text                  # no cell records the finger targets' steps
    # with them: hand-over 0.1 and 0.3 rad -> 0.200, inside 0.0 and 0.02 -> 0.010, after the axes columns
    for r, (h, i) in zip(rows, ((0.1, 0.0), (0.3, 0.02))):
        r.update(handover_finger_rad=h, inside_finger_rad=i)
    write_episodes_csv(res / "drawer_admitdiff" / "episodes.csv", rows)
    cells = cells_table(*find_runs([res])).split("The steady pull per world axis")[1]
    assert "| drawer_admitdiff | 0.50 / 0.25 / 1.50 | +0.10 / +0.00 / -1.50 | 0.200 / 0.010 |" in cells
    # and the p_d jitter in mm: y 1 and 3 mm -> 2.00, x and z the same in both episodes
    for r, jy in zip(rows, (1e-3, 3e-3)):
        r.update(pd_jitter_x_m=4e-3, pd_jitter_y_m=jy, pd_jitter_z_m=5e-4)
    write_episodes_csv(res / "drawer_admitdiff" / "episodes.csv", rows)
    cells = cells_table(*find_runs([res])).split("The steady pull per world axis")[1]
    assert "| finger step hand-over / inside (rad) | p_d jitter x / y / z (mm) |" in cells
    assert "| +0.10 / +0.00 / -1.50 | 0.200 / 0.010 | 4.00 / 2.00 / 0.50 |" in cells
    # and the chatter per axis (N^2): z 0.1 and 0.3 -> 0.20
    for r, cz in zip(rows, (0.1, 0.3)):
        r.update(chatter_x_n2=0.05, chatter_y_n2=0.01, chatter_z_n2=cz)
    write_episodes_csv(res / "drawer_admitdiff" / "episodes.csv", rows)
    cells = cells_table(*find_runs([res])).split("The steady pull per world axis")[1]
    assert "| p_d jitter x / y / z (mm) | chatter x / y / z (N^2) |" in cells
    assert "| 4.00 / 2.00 / 0.50 | 0.05 / 0.01 / 0.20 |" in cells


def test_report_reads_results_written_before_the_tracking_columns(tmp_path):
    """An episodes.csv without the issue-23 columns still reports: those cells read '–'."""
    import csv

    res = tmp_path / "old"
    _run(res, "drawer", "admitdiff", 2, 2, 4.0)
    rows = list(csv.DictReader(open(res / "episodes.csv")))
    old = ("seed", "success", "duration_s", "contact_fraction", "force_mean_n", "force_std_n", "force_peak_n",
           "tracking_rmse_n", "jerk_rms", "latency_ms_p50")
    with open(res / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    text = build_report([res], tmp_path / "rep").read_text()
    assert "| Dragging | AdmitDiff (ours) | 0.80 | – | – | –, – | – / – | – / – |" in text


def test_report_markdown_copies_media_and_links_them_from_elsewhere(tmp_path):
    """The text placed in another folder (reproduce.py's results file) links plots and copied videos there."""
    import re

    res = tmp_path / "results"
    for method, force in (("dp", 9.0), ("admitdiff", 4.0)):
        _run(res / f"drawer_{method}", "drawer", method, 10, 20, force)
        for i in range(3):
            (res / f"drawer_{method}" / "videos").mkdir(exist_ok=True)
            (res / f"drawer_{method}" / "videos" / f"ep_{1000 + i}.mp4").write_bytes(b"\0" * 64)
    from admitdiff.evaluation.report import report_markdown

    doc = tmp_path / "docs"
    media = doc / "media" / "study"
    text = report_markdown([res], media, videos_per_cell=1, copy_videos=True, link_prefix="media/study/")
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert len([v for v in links if v.endswith(".mp4")]) == 2  # one per cell
    assert len([p for p in links if p.endswith(".png")]) == 2   # box plot, drawer tracking (no door run)
    for link in links:
        assert (doc / link).is_file(), link


def _cell(root, task, method, seeds, means, peaks, successes, split="dev", failure="time-out", progress=None):
    progress = progress or [math.nan] * len(seeds)
    rows = [dict(seed=sd, success=i < successes, duration_s=2.0, contact_fraction=0.5, force_mean_n=m, force_std_n=0.5,
                 force_peak_n=p, tracking_rmse_n=1.0, jerk_rms=1.0, latency_ms_p50=2.0, task_progress=g,
                 outcome="success" if i < successes else (failure if i == successes else "time-out"))
            for i, (sd, m, p, g) in enumerate(zip(seeds, means, peaks, progress))]
    atomic_write_json(root / "meta.json", {"task": task, "method": method, "trials": len(rows), "split": split,
                                           "seed": 0})
    write_episodes_csv(root / "episodes.csv", rows)


def test_force_figures_and_reduction_match_numbers_computed_by_hand(tmp_path):
    """Per-episode numbers chosen by hand; every figure of the force table and the reduction computed here."""
    from admitdiff.evaluation.report import report_markdown

    res, seeds = tmp_path / "results", [11, 13, 15]
    _cell(res / "drawer_admitdiff", "drawer", "admitdiff", seeds, [2.0, 4.0, 6.0], [5.0, 9.0, 7.0], 3)
    _cell(res / "drawer_dp", "drawer", "dp", seeds, [8.0, 10.0, 12.0], [20.0, 30.0, 10.0], 1,
          progress=[0.1, 0.02, 0.004])
    _cell(res / "drawer_cp", "drawer", "cp", seeds, [6.0, 6.0, 9.0], [9.0, 9.0, 12.0], 2)
    _cell(res / "door_dp", "door", "dp", seeds[:2], [6.0, 6.0], [7.0, 7.0], 0, progress=[-0.001, -0.003])
    _cell(res / "door_admitdiff", "door", "admitdiff", seeds[:2], [3.0, 3.0], [4.0, 6.0], 2)
    _cell(res / "door_cp", "door", "cp", seeds[:2], [4.0, 4.0], [5.0, 5.0], 1)
    text = report_markdown([res], tmp_path / "rep")
    # drawer AdmitDiff: mean of (2, 4, 6) = 4, std across episodes (ddof 1) = 2, median of peaks (5, 9, 7) = 7;
    # DP: 10 +- 2, median peak 20; CP: mean 7, std sqrt(((-1)^2 + (-1)^2 + 2^2) / 2) = 1.732, median peak 9
    force_rows = {line.split(" | ")[0]: line for line in text.splitlines() if "(peak" in line}
    assert force_rows["| AdmitDiff (ours)"] == "| AdmitDiff (ours) | 3.0 ± 0.0 (peak 5.0) | 4.0 ± 2.0 (peak 7.0) |"
    assert force_rows["| Diffusion policy"] == "| Diffusion policy | 6.0 ± 0.0 (peak 7.0) | 10.0 ± 2.0 (peak 20.0) |"
    assert force_rows["| Consistency policy"] == "| Consistency policy | 4.0 ± 0.0 (peak 5.0) | 7.0 ± 1.7 (peak 9.0) |"
    # baselines: door (6 + 4) / 2 = 5, drawer (10 + 7) / 2 = 8.5. Mean of ratios: 1 - (3/5 + 4/8.5) / 2 = 46.47 %;
    # ratio of means: 1 - (3 + 4) / (5 + 8.5) = 48.15 %
    assert "46.5% as the mean over 2 tasks" in text and "meets the 40% goal" in text
    assert "48.1% as 1 - mean(F_AdmitDiff) / mean(F_baselines)" in text
    # success: drawer 3/3, 1/3, 2/3; door 2/2
    assert "| AdmitDiff (ours) | 100% [34, 100] (n=2) | 100% [44, 100] (n=3) | 100% |" in text
    assert "every method of a task ran the same world seeds" in text
    # outcomes: DP on the drawer 1 success, 2 time-outs that opened it 0.02 and 0.004 m (median 0.012; the
    # success's 0.1 is left out); CP recorded no progress; AdmitDiff's three all succeeded
    assert "| Dragging | Diffusion policy | 1 | 2 | 0.012 m open (n=2) |" in text
    assert "| Dragging | Consistency policy | 2 | 1 | – |" in text
    assert "| Dragging | AdmitDiff (ours) | 3 | 0 | none failed |" in text
    # the door's DP: median of -0.001 and -0.003 rad = -0.002, printed at 2 decimals as 0.00 (not -0.00)
    assert "| DoorOpening | Diffusion policy | 0 | 2 | 0.00 rad open (n=2) |" in text


def test_outcome_column_round_trips_and_counts(tmp_path):
    from admitdiff.evaluation.results import RunResults

    _cell(tmp_path / "c", "insertion", "dp", [1, 3, 5, 7], [1.0] * 4, [2.0] * 4, 1, failure="jam")
    s = RunResults(tmp_path / "c").summary()
    assert s["outcomes"] == {"success": 1, "time-out": 2, "jam": 1}


def test_a_cell_on_other_seeds_or_another_split_is_reported(tmp_path):
    from admitdiff.evaluation.report import find_runs
    from admitdiff.evaluation.results import seed_problems

    res = tmp_path / "results"
    _cell(res / "drawer_admitdiff", "drawer", "admitdiff", [11, 13], [2.0, 4.0], [5.0, 9.0], 2)
    _cell(res / "drawer_dp", "drawer", "dp", [11, 13], [8.0, 10.0], [20.0, 30.0], 1)
    assert seed_problems(find_runs([res])[0]) == []
    _cell(res / "drawer_cp", "drawer", "cp", [11, 17], [6.0, 6.0], [9.0, 9.0], 2)           # one other seed
    _cell(res / "door_admitdiff", "door", "admitdiff", [12], [3.0], [4.0], 1)
    _cell(res / "door_dp", "door", "dp", [12], [6.0], [7.0], 0, split="test")                # another split
    problems = seed_problems(find_runs([res])[0])
    assert len(problems) == 2
    assert any("drawer_cp" in p and "other world seeds" in p for p in problems)
    assert any("door" in p and "test split" in p for p in problems)


def test_two_runs_of_one_cell_are_named_and_the_table_uses_the_last(tmp_path):
    """A study's results and its budget curve passed together give two AdmitDiff door cells: the report says so
    (naming both) and its success row is the second folder's, 1 of 2, not the first's 2 of 2."""
    from admitdiff.evaluation.report import report_markdown

    a, b = tmp_path / "results", tmp_path / "results_curve"
    _cell(a / "door_admitdiff", "door", "admitdiff", [11, 13], [3.0, 3.0], [4.0, 6.0], 2)
    _cell(b / "door_admitdiff_teacher2000", "door", "admitdiff", [11, 13], [3.0, 3.0], [4.0, 6.0], 1)
    text = report_markdown([a, b], tmp_path / "rep")
    assert "| AdmitDiff (ours) | 50% [9, 91] (n=2) | 50% |" in text   # Wilson 95 % of 1/2: [0.095, 0.905]
    line = next(ln for ln in text.splitlines() if "2 runs" in ln)
    assert "door/admitdiff" in line and str(a / "door_admitdiff") in line
    assert line.endswith(f"the tables use the last, `{b / 'door_admitdiff_teacher2000'}`")
    assert "## Missing or partial results" in text


def test_cells_table_notes_each_execution_option(tmp_path):
    """The execution column names every option a cell ran with, from its meta.json (execution and admittance)."""
    from admitdiff.evaluation.report import cells_table, find_runs

    res = tmp_path / "results"
    _run(res / "a_plain", "drawer", "admitdiff", 2, 2, 4.0)
    _run(res / "b_options", "drawer", "admitdiff", 2, 2, 4.0)
    atomic_write_json(res / "b_options" / "meta.json", {
        "task": "drawer", "method": "admitdiff", "trials": 2, "mode": "admittance",
        "execution": {"execute_points": 3, "ensemble": 0.01, "blend_points": 0, "ensemble_taper": True,
                      "samples_per_chunk": 64, "pos_offset_m": [0.0, 0.0, -0.0021]},
        "admittance": {"mass": 6.0, "damping": [550, 100, 100], "feedforward_cutoff_hz": 0.5}})
    table = cells_table(*find_runs([res])).split("The steady pull")[0]
    row = next(line for line in table.splitlines() if line.startswith("| b_options |"))
    assert "| 3 / 0.01 / off, tapered, mean of 64 samples, v_d low-passed at 0.5 Hz, B 550 / 100 / 100 N s/m, " \
        "p_d offset +0 / +0 / -2.1 mm |" in row
    plain = next(line for line in table.splitlines() if line.startswith("| a_plain |"))
    assert "low-passed" not in plain and "tapered" not in plain
