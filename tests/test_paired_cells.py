"""tools/paired_cells.py: McNemar's exact test on the seeds where two cells differ, for success and for an
outcome, against hand-computed counts and binomial tails."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from admitdiff.evaluation.results import atomic_write_json, write_episodes_csv

ROOT = Path(__file__).resolve().parents[1]


def _cell(path: Path, outcomes: list[str]) -> Path:
    rows = [dict(seed=1001 + 2 * i, success=o == "success", duration_s=5.0, force_mean_n=1.0, outcome=o)
            for i, o in enumerate(outcomes)]
    write_episodes_csv(path / "episodes.csv", rows)
    atomic_write_json(path / "meta.json", {"task": "draw", "trials": len(rows), "split": "test"})
    return path


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "tools" / "paired_cells.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


@pytest.fixture
def cells(tmp_path):
    s, t, b = "success", "time-out", "broken tip"
    # seed by seed: A breaks 2 tips (seeds 1, 2), B 8 (seeds 1, 3-9); A succeeds on 3-7, B on 2 and 10
    a = _cell(tmp_path / "a", [b, b, s, s, s, s, s, t, t, t])
    bb = _cell(tmp_path / "b", [b, s, b, b, b, b, b, b, b, s])
    return a, bb


def test_broken_tips_and_successes_by_hand(cells):
    a, b = cells
    res = _run(a, b, "--outcome", "broken tip")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    # discordant: A only seed 2, B only seeds 3-9 (7): two-sided exact p = 2 (C(8,0) + C(8,1)) / 2^8 = 18 / 256
    assert (out["event"], out["a_events"], out["b_events"], out["a_only"], out["b_only"]) == ("broken tip", 2, 8, 1, 7)
    assert out["same_outcome"] == 2 and out["mcnemar_exact_p"] == pytest.approx(18 / 256, abs=1e-4)
    ok = json.loads(_run(a, b).stdout)
    # success: A only 3-7 (5), B only 2 and 10 (2): p = 2 (1 + 7 + 21) / 128 = 58 / 128
    assert (ok["event"], ok["a_events"], ok["b_events"], ok["a_only"], ok["b_only"]) == ("success", 5, 2, 5, 2)
    assert ok["mcnemar_exact_p"] == pytest.approx(58 / 128, abs=1e-4)


def test_other_seeds_or_an_unknown_outcome_are_refused(cells, tmp_path):
    a, _ = cells
    other = _cell(tmp_path / "c", ["success"] * 9)
    res = _run(a, other)
    assert res.returncode != 0 and "different seeds" in res.stderr
    res = _run(a, a, "--outcome", "exploded")
    assert res.returncode == 2 and "invalid choice" in res.stderr


def test_a_tiny_p_value_is_not_rounded_to_zero(tmp_path):
    a = _cell(tmp_path / "a", ["success"] * 20)
    b = _cell(tmp_path / "b", ["time-out"] * 20)
    out = json.loads(_run(a, b).stdout)
    # 20 discordant worlds, all A's: two-sided exact p = 2 / 2^20
    assert out["a_only"] == 20 and out["mcnemar_exact_p"] == pytest.approx(2 / 2 ** 20, rel=1e-2)
