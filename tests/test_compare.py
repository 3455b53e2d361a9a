"""compare: McNemar's exact test and the cameras-beside-object-state table, on hand-made cells with hand-computed
counts, Wilson intervals and binomial tails; the table as a generated block of a results file."""

import pytest

from admitdiff.evaluation import published
from admitdiff.evaluation.compare import mcnemar
from admitdiff.evaluation.results import atomic_write_json, write_episodes_csv

CAMERAS = {"ee_pos": [3], "image_global": [3, 96, 96], "wrench": [6]}
OBJECT = {"ee_pos": [3], "object_state": [4], "wrench": [6]}


def _cell(path, outcomes, obs_spec, task="drawer", method="admitdiff"):
    rows = [dict(seed=1001 + 2 * i, success=o == "success", duration_s=5.0, force_mean_n=1.0, outcome=o)
            for i, o in enumerate(outcomes)]
    write_episodes_csv(path / "episodes.csv", rows)
    atomic_write_json(path / "meta.json", {"task": task, "method": method, "trials": len(rows), "split": "test",
                                           "seed": 0, "policy_config": {"obs_spec": obs_spec}})
    return path


def test_mcnemar_by_hand():
    a = {s: s < 3 for s in range(10)}                 # successes on 0-2
    b = {s: s < 8 for s in range(10)}                 # on 0-7
    t = mcnemar(a, b)
    # discordant: b only on 3-7 (5), a only none: p = 2 * (1/2)^5 = 1/16
    assert (t["a_only"], t["b_only"], t["same_outcome"], t["a_events"], t["b_events"]) == (0, 5, 5, 3, 8)
    assert t["mcnemar_exact_p"] == pytest.approx(1 / 16, rel=1e-3)
    assert mcnemar(a, a)["mcnemar_exact_p"] == 1.0
    with pytest.raises(ValueError, match="different seeds"):
        mcnemar(a, {s: True for s in range(1, 11)})


def test_the_compare_block_pairs_cameras_with_object_state(tmp_path):
    s, t, j = "success", "time-out", "jam"
    _cell(tmp_path / "docs/results/cam/drawer_admitdiff", [s, s, s, t, t, t, t, t, j, j], CAMERAS)
    _cell(tmp_path / "docs/results/obj/drawer_admitdiff", [s] * 8 + [t, t], OBJECT)
    _cell(tmp_path / "docs/results/cam/drawer_cp", [s] * 10, CAMERAS, method="cp")   # no object-state pair
    md = tmp_path / "docs" / "results_x.md"
    md.write_text(published.block(md.parent, "results/cam,results/obj", 4, kind="compare") + "\n")
    text = md.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| Dragging | AdmitDiff"))
    # 3/10: Wilson 95 % [10.8, 60.3] %; 8/10: [49.0, 94.3] %; worlds 0 / 5, p = 1/16 = 0.0625
    assert "3/10 = 30% [11, 60]" in row and "8/10 = 80% [49, 94]" in row, row
    assert "0 / 5 (p = 0.062)" in row and "time-out 5, jam 2" in row, row
    assert "drawer/cp: only a cell from cameras (no pair)" in text
    assert published.check(md) == []
    md.write_text(text.replace("8/10 = 80%", "9/10 = 90%"))                        # a hand edit is caught
    assert len(published.check(md)) == 1
