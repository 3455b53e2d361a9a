"""Recomputable results (issue 18 item 5): every committed table is a generated block of committed per-episode
files, regenerated and compared here; a hand-built folder with known numbers checks every figure by hand."""

import subprocess
import sys
from pathlib import Path

import pytest

from admitdiff.evaluation import published
from admitdiff.evaluation.results import atomic_write_json, write_episodes_csv

ROOT = Path(__file__).resolve().parents[1]


def test_every_committed_table_agrees_with_its_per_episode_files():
    files = [p for p in sorted((ROOT / "docs").glob("*.md")) if published.blocks(p)]
    srcs = [s for p in files for s in published.blocks(p)]
    # docs/results.md holds the drawer demo (new and old path) and robosuite Wipe as generated blocks
    assert {"results/demo_drawer_c8e45a3", "results/demo_drawer_oldpath_71a8079",
            "results/study_robosuite_wipe"} <= set(srcs)
    for p in files:
        assert published.check(p) == [], p
    for s in {part for src in srcs for part in src.split(",")}:  # each block's folders hold per-episode files only
        cells = [c for c in (ROOT / "docs" / s).iterdir() if c.is_dir()]
        assert cells and all({f.name for f in c.iterdir()} <= set(published.CELL_FILES) for c in cells), s
    res = subprocess.run([sys.executable, str(ROOT / "tools" / "reproduce.py"), "--check"], capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0 and "all agree" in res.stdout, res.stdout + res.stderr


def _cell(root, method, means, peaks, successes, hits, seeds=(1001, 1003, 1005, 1007), split="test", name=None,
          **meta):
    rows = []
    for i, seed in enumerate(seeds):
        ok = i < successes
        rows.append(dict(seed=seed, success=ok, duration_s=5.0, contact_fraction=0.5, force_mean_n=means[i],
                         force_std_n=1.0, force_peak_n=peaks[i], tracking_rmse_n=1.0, jerk_rms=1.0,
                         latency_ms_p50=1.0, steady_rmse_n=0.5, steady_fraction=0.3, chatter_n2=0.1,
                         force_limit_hits=hits[i], handover_pd_m=0.002, inside_pd_m=0.001, handover_fd_n=0.1,
                         inside_fd_n=0.1, task_progress=0.1, outcome="success" if ok else "time-out"))
    name = name or f"drawer_{method}"
    write_episodes_csv(root / name / "episodes.csv", rows)
    atomic_write_json(root / name / "meta.json",
                      {"task": "drawer", "method": method, "trials": len(seeds), "seed": 0, "split": split, **meta})


@pytest.fixture
def study(tmp_path):
    src = tmp_path / "results" / "hand"
    # AdmitDiff: 3 of 4 succeed; per-episode contact means 4, 6, 8, 10 N; peaks 10, 20, 30, 100 N
    _cell(src, "admitdiff", [4.0, 6.0, 8.0, 10.0], [10.0, 20.0, 30.0, 100.0], 3, [0, 5, 0, 3])
    # DP: 1 of 4; means 10, 12, 14, 16 N; peaks 20, 22, 24, 26 N; the limit never acted
    _cell(src, "dp", [10.0, 12.0, 14.0, 16.0], [20.0, 22.0, 24.0, 26.0], 1, [0, 0, 0, 0])
    md = tmp_path / "results.md"
    md.write_text("# Results\n\nSome prose.\n\n" + published.block(tmp_path, "results/hand", 3) + "\n\nMore prose.\n")
    return tmp_path, src, md


def test_generated_figures_against_hand_computed_numbers(study):
    tmp_path, src, md = study
    text = md.read_text()
    # Wilson 95 % for 3/4: centre (0.75 + z^2/8) / (1 + z^2/4) = 0.6275, half-width
    # z sqrt(0.75 * 0.25 / 4 + z^2 / 64) / (1 + z^2 / 4) = 0.3269 -> [30, 95] %; for 1/4: [5, 70] %
    assert "| AdmitDiff (ours) | 75% [30, 95] (n=4) | 75% |" in text
    assert "| Diffusion policy | 25% [5, 70] (n=4) | 25% |" in text
    # means 7.0 and 13.0 N; std across episodes sqrt(20 / 3) = 2.58 for both; median peaks 25.0 and 23.0 N
    assert "| AdmitDiff (ours) | 7.0 ± 2.6 (peak 25.0) |" in text
    assert "| Diffusion policy | 13.0 ± 2.6 (peak 23.0) |" in text
    # the force limit acted in 2 of AdmitDiff's 4 episodes, (5 + 3) / 4 = 2 substeps per episode
    assert "| Dragging | AdmitDiff (ours) | 1.00 | 0.50 | 0.10 | 2/4, 2 |" in text
    assert "| Dragging | Diffusion policy | 1.00 | 0.50 | 0.10 | 0/4, 0 |" in text
    # outcomes counted per cell; one task, so both reduction formulas give 1 - 7 / 13 = 46.2 %
    assert "| Dragging | AdmitDiff (ours) | 3 | 1 |" in text and "| Dragging | Diffusion policy | 1 | 3 |" in text
    assert "46.2% as the mean over 1 tasks" in text and "46.2% as 1 - mean(F_AdmitDiff)" in text
    assert "evaluation split test" in text and "every method of a task ran the same world seeds" in text
    assert "Some prose." in text and "More prose." in text
    assert published.check(md) == []


def test_check_fails_on_an_edited_cell_an_edited_csv_or_a_missing_folder(study):
    tmp_path, src, md = study
    good = md.read_text()
    # a hand-edited table cell
    md.write_text(good.replace("| AdmitDiff (ours) | 75% [30, 95] (n=4) | 75% |", "| AdmitDiff (ours) | 80% [30, 95] (n=4) | 80% |"))
    bad = published.check(md)
    assert len(bad) == 1 and "results/hand" in bad[0] and "80%" in bad[0] and "75%" in bad[0]
    # a per-episode file changed under a table that was not regenerated: one episode's force
    md.write_text(good)
    csv = src / "drawer_dp" / "episodes.csv"
    csv.write_text(csv.read_text().replace(",16.0,", ",18.0,", 1))
    bad = published.check(md)
    assert len(bad) == 1 and "13.5 ±" in bad[0]   # (10 + 12 + 14 + 18) / 4 = 13.5 N
    # regenerating takes the files' numbers; then the check agrees again
    assert published.regenerate(md) == 1 and published.check(md) == []
    assert "| Diffusion policy | 13.5 ±" in md.read_text() and "Some prose." in md.read_text()
    # the folder gone
    (src / "drawer_dp" / "episodes.csv").unlink()
    (src / "drawer_dp" / "meta.json").unlink()
    (src / "drawer_dp").rmdir()
    assert len(published.check(md)) == 1
    import shutil

    shutil.rmtree(src)
    assert "is missing" in published.check(md)[0]


def test_a_cell_on_other_seeds_is_flagged_in_the_block(tmp_path):
    src = tmp_path / "results" / "mixed"
    _cell(src, "admitdiff", [4.0] * 4, [10.0] * 4, 2, [0] * 4)
    _cell(src, "dp", [9.0] * 4, [10.0] * 4, 2, [0] * 4, seeds=(1001, 1003, 1005, 1009))
    text = published.generate(tmp_path, "results/mixed")
    assert "NOT every method of a task ran the same world seeds" in text
    assert "results/mixed/drawer_dp ran other world seeds" in text or "results/mixed/drawer_admitdiff ran other" in text
    assert str(tmp_path) not in text   # no path of this machine in a committed block


def test_publish_copies_only_the_per_episode_files(tmp_path):
    runs = tmp_path / "run" / "results"
    _cell(runs, "admitdiff", [4.0] * 4, [10.0] * 4, 2, [0] * 4)
    (runs / "drawer_admitdiff" / "traces").mkdir()
    (runs / "drawer_admitdiff" / "traces" / "ep_1001.npz").write_bytes(b"x")
    (runs / "report").mkdir()  # not a cell
    out = published.publish(runs, tmp_path / "docs" / "results" / "x")
    assert [p.name for p in out] == ["drawer_admitdiff"]
    assert sorted(f.name for f in out[0].iterdir()) == ["episodes.csv", "meta.json"]
    assert (out[0] / "episodes.csv").read_bytes() == (runs / "drawer_admitdiff" / "episodes.csv").read_bytes()
    _cell(runs, "dp", [9.0] * 4, [10.0] * 4, 2, [0] * 4)
    named = published.publish(runs, tmp_path / "docs" / "results" / "y", names=["drawer_dp", "door_dp"])
    assert [p.name for p in named] == ["drawer_dp"]                 # only the named cells that exist
    assert sorted(p.name for p in (tmp_path / "docs" / "results" / "y").iterdir()) == ["drawer_dp"]


def test_cells_block_is_one_row_per_cell_of_an_ablation(tmp_path):
    """One export under two execution settings: both rows, each with what ran (meta.json) and its figures."""
    src = tmp_path / "results" / "ablation"
    _cell(src, "admitdiff", [4.0, 6.0, 8.0, 10.0], [10.0, 20.0, 30.0, 100.0], 3, [0, 5, 0, 3], name="plain",
          mode="admittance", execution={"execute_points": 8, "ensemble": None, "blend_points": 0})
    _cell(src, "admitdiff", [4.0] * 4, [10.0] * 4, 4, [0] * 4, name="ensembled", mode="admittance",
          execution={"execute_points": 3, "ensemble": 0.01, "blend_points": 0})
    md = tmp_path / "r.md"
    md.write_text(published.block(tmp_path, "results/ablation", 4, kind="cells") + "\n")
    text = md.read_text()
    assert text.startswith("<!-- admitdiff:cells results/ablation level=4 -->")
    rows = [line for line in text.splitlines() if line.startswith("| ensembled") or line.startswith("| plain")]
    assert rows[0] == ("| ensembled | AdmitDiff (ours), admittance | 3 / 0.01 / off | 100% [51, 100] (n=4) | 0.50 | "
                       "1.00 | 0.10 | 0/4, 0 | 4.0 ± 0.0 (peak 10.0) | success 4 |")
    assert rows[1] == ("| plain | AdmitDiff (ours), admittance | 8 / off / off | 75% [30, 95] (n=4) | 0.50 | 1.00 | "
                       "0.10 | 2/4, 2 | 7.0 ± 2.6 (peak 25.0) | success 3, time-out 1 |")
    assert published.check(md) == []
    md.write_text(text.replace("| 3 / 0.01 / off |", "| 3 / 0.02 / off |"))
    assert len(published.check(md)) == 1


def test_cells_block_names_a_ddpm_cells_sampler(tmp_path):
    """DP under two samplers (one network): each row says which sampler and how many steps ran (its meta.json)."""
    src = tmp_path / "results" / "samplers"
    ddpm = {"num_train_steps": 100, "num_inference_steps": 100, "max_beta": 0.999, "eta": 0.0}
    _cell(src, "dp", [4.0] * 4, [10.0] * 4, 1, [0] * 4, name="ddim16", mode="position",
          sampler={"kind": "ddpm", "num_steps": 16, "ddpm": {**ddpm, "inference": "ddim"}})
    _cell(src, "dp", [4.0] * 4, [10.0] * 4, 2, [0] * 4, name="export_default", mode="position",
          sampler={"kind": "ddpm", "num_steps": None, "ddpm": {**ddpm, "inference": "ancestral"}})
    _cell(src, "admitdiff", [4.0] * 4, [10.0] * 4, 2, [0] * 4, name="student", mode="admittance",
          sampler={"kind": "student", "num_steps": None, "ddpm": {**ddpm, "inference": "ancestral"}})
    text = published.block(tmp_path, "results/samplers", 4, kind="cells")
    assert "| ddim16 | Diffusion policy (DDIM, 16 steps), position |" in text
    assert "| export_default | Diffusion policy (DDPM, 100 steps), position |" in text
    assert "| student | AdmitDiff (ours), admittance |" in text


def test_published_name_keeps_two_studies_of_one_preset_apart():
    """A results file named results_<name>.md publishes under <name>; none (or another name) under the preset's
    and split's, so the drawer's pseudo-Huber rerun could not overwrite the committed L2 test cells."""
    assert published.published_name("docs/results_long_test_ph.md", "long", False, "test") == "long_test_ph"
    assert published.published_name(None, "long", False, "test") == "long_test"
    assert published.published_name(None, "study", True, "dev") == "study_vision"
    assert published.published_name(None, "long", True, "test") == "long_vision_test"
    assert published.published_name("out/summary.md", "smoke", False, "dev") == "smoke"
    assert published.published_name("docs/results_.md", "smoke", False, "dev") == "smoke"
