"""The demo's overall progress line: stage weights and the time-left estimate, with a fake clock."""

from __future__ import annotations

import pytest

from admitdiff import progress as prog


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _three_stages(monkeypatch):
    """A fake clock, the log's lines, three stages of 10, 30 and 60 s of weight, and their progress line."""
    clock = Clock()
    monkeypatch.setattr(prog.time, "perf_counter", clock)
    lines = []
    stages = [prog.Stage("a", 10.0), prog.Stage("b", 30.0), prog.Stage("c", 60.0)]
    return clock, lines, stages, prog.StudyProgress(stages, log=lines.append, enabled=False)


def test_time_left_scales_the_remaining_weights_by_the_measured_rate(monkeypatch):
    clock, lines, stages, p = _three_stages(monkeypatch)
    assert p.remaining_s() == pytest.approx(100.0)          # nothing measured yet: the weights as they are
    with p.stage(stages[0]):
        clock.t += 20.0                                      # the first stage took twice its weight
    assert p.remaining_s() == pytest.approx(90.0 * 2.0)      # (30 + 60) s of weight at 2 s per weight second
    with p.stage(stages[1]):
        clock.t += 30.0                                      # 50 s for 40 weight s: 1.25
    assert p.remaining_s() == pytest.approx(60.0 * 50.0 / 40.0)
    p.close()
    assert lines[0] == "a: stage 1/3, 00:00 elapsed, ~01:40 left"
    assert lines[1] == "b: stage 2/3, 00:20 elapsed, ~03:00 left"


def test_stage_weights():
    assert prog.stage_weight("collect", n=40, workers=2) == pytest.approx(40 * prog.COLLECT_S_PER_EPISODE / 2)
    assert prog.stage_weight("train", n=2000, method="admitdiff_teacher") == pytest.approx(2000 * 0.09)
    assert prog.stage_weight("train", n=400, method="cp_student") == pytest.approx(400 * 0.42)
    assert prog.stage_weight("train", n=2000, method="dp") == pytest.approx(2000 * 0.075)
    assert prog.stage_weight("eval", n=10, workers=2, method="dp") == pytest.approx(10 * 17.0 / 2)
    assert prog.stage_weight("eval", n=10, workers=2, method="admitdiff_wo_fc") == pytest.approx(10 * 4.0 / 2)
    with pytest.raises(ValueError, match="kind"):
        prog.stage_weight("render", n=1)


def test_side_by_side_stages_count_when_they_end_in_any_order(monkeypatch):
    clock, lines, stages, p = _three_stages(monkeypatch)
    p.begin(stages[0])
    p.begin(stages[1])
    assert p.running == ["a", "b"] and p.done == 0
    clock.t += 15.0
    p.end(stages[1])                                         # b (30 s of weight) ends first, after 15 s
    assert p.remaining_s() == pytest.approx((10.0 + 60.0) * 15.0 / 30.0)
    p.begin(stages[2])
    p.end(stages[0])
    assert p.done == 2 and p.running == ["c"]
    assert p.remaining_s() == pytest.approx(60.0 * 15.0 / 40.0)
    p.close()
    assert [line.split(":")[0] for line in lines] == ["a", "b", "c"]
    assert lines[2].startswith("c: stage 3/3, 00:15 elapsed")
