"""Stages side by side (admitdiff.schedule): the study's stage graph, the critical-path order, and the runner
with real spawned processes (each stage a sleep or a library call that fails), checked on the order of events."""

from __future__ import annotations

import time

import pytest

from admitdiff import pipeline, schedule
from admitdiff.errors import UserError
from admitdiff.progress import Stage


def _plan(*entries: tuple[str, str, str, float]) -> list[tuple]:
    return [(Stage(f"{kind} {task} {name}".strip(), w), kind, task, name) for kind, task, name, w in entries]


def test_the_study_graph_waits_for_collection_teachers_and_the_evaluated_run(tmp_path):
    plan = pipeline._pending(["drawer"], pipeline.PRESETS["smoke"], tmp_path, tmp_path / "results",
                             ("collect", "train", "eval"))
    names = [f"{kind}:{name}" for _, kind, _, name in plan]
    deps = schedule.dependencies(plan)
    got = {names[i]: sorted(names[j] for j in d) for i, d in enumerate(deps)}
    assert got == {
        "collect:": [],
        "train:admitdiff_teacher": ["collect:"], "train:dp": ["collect:"], "train:cp_teacher": ["collect:"],
        "train:admitdiff_student": ["collect:", "train:admitdiff_teacher"],
        "train:cp_student": ["collect:", "train:cp_teacher"],
        "eval:dp": ["collect:", "train:dp"], "eval:cp": ["collect:", "train:cp_student"],
        "eval:admitdiff_wo_fc": ["collect:", "train:admitdiff_student"],
        "eval:admitdiff": ["collect:", "train:admitdiff_student"],
    }


def test_stages_already_done_are_not_waited_for_and_other_tasks_are_independent():
    plan = _plan(("train", "drawer", "admitdiff_student", 1), ("eval", "drawer", "admitdiff", 1),
                 ("eval", "door", "admitdiff", 1))
    assert schedule.dependencies(plan) == [set(), {0}, set()]   # the teacher and the collections are done
    with pytest.raises(ValueError, match="curve"):
        schedule.dependencies(_plan(("curve_train", "drawer", "x", 1)))


def test_critical_path_sums_the_longest_chain_below_each_stage():
    plan = _plan(("collect", "t", "", 10), ("train", "t", "admitdiff_teacher", 100), ("train", "t", "dp", 80),
                 ("train", "t", "admitdiff_student", 50), ("eval", "t", "admitdiff", 7), ("eval", "t", "dp", 60))
    rank = schedule.critical_path(plan, schedule.dependencies(plan))
    # by hand: eval dp 60; dp 80 + 60; eval admitdiff 7; student 50 + 7; teacher 100 + 57; collect 10 + max(157, 140)
    assert rank == [167, 157, 140, 57, 7, 60]


def _run(plan, lanes, args_of):
    events = []
    schedule.run_side_by_side(plan, lanes, args_of[0], args_of[1], on_start=lambda i: events.append(("start", i)),
                              on_end=lambda i, value, wall: events.append(("end", i, value, wall)))
    return events


def test_two_lanes_run_independent_stages_at_once_and_dependents_after_their_needs():
    # the weights only order the start (critical path); each stage sleeps 0.3 s in its own spawned process
    plan = _plan(("collect", "t", "", 1), ("train", "t", "admitdiff_teacher", 100), ("train", "t", "dp", 50),
                 ("train", "t", "cp_teacher", 80), ("train", "t", "admitdiff_student", 40),
                 ("eval", "t", "dp", 1))
    events = _run(plan, 2, (time.sleep, lambda e: (0.3,)))
    order = [(e[0], e[1]) for e in events]
    assert sorted(i for kind, i in order if kind == "end") == list(range(len(plan)))   # each once, all done
    pos = {ev: k for k, ev in enumerate(order)}
    for i, needs in enumerate(schedule.dependencies(plan)):
        assert all(pos[("end", j)] < pos[("start", i)] for j in needs), (i, order)
    running, most = 0, 0
    for kind, _ in order:
        running += 1 if kind == "start" else -1
        most = max(most, running)
    assert most == 2                     # never more than the lanes, and two at once did happen
    # after the collection: the two heads of the longest chains (teacher 100 + 40, cp_teacher 80) start first
    assert {i for kind, i in order[2:4] if kind == "start"} == {1, 3}
    assert all(e[2] is None and e[3] > 0 for e in events if e[0] == "end")   # time.sleep returns None


def test_a_failed_stage_stops_new_ones_lets_running_ones_finish_and_raises_its_message():
    # each stage calls pipeline.runs_for in its process: a UserError for an unknown method, else the runs it needs
    plan = _plan(("train", "t", "admitdiff_teacher", 10), ("train", "t", "dp", 5),
                 ("train", "t", "admitdiff_student", 1))
    args = {"admitdiff_teacher": (("no_such_method",),), "dp": (("dp",),), "admitdiff_student": (("cp",),)}
    events = []
    with pytest.raises(UserError, match="no_such_method"):
        schedule.run_side_by_side(plan, 2, pipeline.runs_for, lambda e: args[e[3]],
                                  on_start=lambda i: events.append(("start", i)),
                                  on_end=lambda i, value, wall: events.append(("end", i, value)))
    assert ("end", 1, ("dp",)) in events      # DP, started beside the failed teacher, finished (its value back)
    assert ("start", 2) not in events         # the student of the failed teacher never started
