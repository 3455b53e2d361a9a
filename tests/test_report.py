"""`admitdiff report` builds from a small results folder: every plot, the table, and what is missing."""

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
                         chatter_n2=force_level / 2, force_limit_hits=3.0, handover_pd_m=0.004, inside_pd_m=0.001,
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
    assert "95% [" in text or "95 %" in text
    assert "Dragging" in text and "DoorOpening" in text
    assert "partial (12 of 20 episodes)" in text
    assert "episodes.csv: missing" in text
    # AdmitDiff 4 N vs the baselines' mean of 9 and 8 N -> 1 - 4/8.5 = 52.9 % reduction: meets the 40 % goal
    assert "52.9%" in text and "meets the 40% goal" in text
    # the tracking table: steady RMSE the mean of 0.5 and 0.6 N, chatter force_level / 2, steps in mm and N
    assert "| Dragging | AdmitDiff (ours) | 0.80 | 0.55 | 2.00 | 3 | 4.00 / 1.00 | 2.00 / 0.25 |" in text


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
    assert "| Dragging | AdmitDiff (ours) | 0.80 | – | – | – | – / – | – / – |" in text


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
