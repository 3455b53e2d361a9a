"""Paired comparisons of evaluation cells that ran the same world seeds: McNemar's exact test, and the table of
the visuomotor setting beside the low-dimensional one (issue 19 item 4).

Two cells of one task that ran the same worlds are compared world by world: of the worlds where exactly one of
them succeeded (the discordant pairs), how many went each way; under "no difference" each is a fair coin, so
the two-sided binomial test on those counts is McNemar's exact test (McNemar 1947; its exact form as in
Fay 2010, "Two-sided exact tests and matching confidence intervals for discrete data").
"""

from __future__ import annotations

from scipy.stats import binomtest

from admitdiff import keys
from admitdiff.evaluation.metrics import wilson_interval
from admitdiff.evaluation.report import TASK_LABELS
from admitdiff.evaluation.results import METHOD_LABELS, METHODS, RunResults, outcome_counts, seeds_line

SETTINGS = ("cameras", "object state")      # the policy's inputs: images (no object state) | object state


def mcnemar(a: dict[int, bool], b: dict[int, bool]) -> dict:
    """McNemar's exact test of an event in ``a`` against ``b``, both {world seed: had the event}, the same seeds.

    Returns the counts (seeds, a_events, b_events, a_only, b_only, same_outcome) and ``mcnemar_exact_p``: the
    two-sided binomial test of a_only out of a_only + b_only at 1/2 (1.0 when no pair is discordant), to 4
    significant digits (27 worlds to 0 is 1.49e-08, not 0)."""
    if set(a) != set(b):
        raise ValueError(f"the cells ran different seeds: {sorted(set(a) ^ set(b))}")
    a_only = sum(a[s] and not b[s] for s in a)
    b_only = sum(b[s] and not a[s] for s in a)
    n = a_only + b_only
    p = binomtest(a_only, n, 0.5).pvalue if n else 1.0
    return {"seeds": len(a), "a_events": sum(a.values()), "b_events": sum(b.values()), "same_outcome": len(a) - n,
            "a_only": a_only, "b_only": b_only, "mcnemar_exact_p": float(f"{float(p):.4g}")}


def events(rows: list[dict], outcome: str | None = None) -> dict[int, bool]:
    """{world seed: the episode had the event} of one cell's episodes.csv rows: success, or (``outcome``) ended
    with that outcome (``keys.OUTCOMES``). Raises ValueError where an episode records no outcome."""
    if outcome is not None and any(not r.get("outcome") for r in rows):
        raise ValueError("episodes.csv records no outcome for some episodes (written before outcomes)")
    return {int(r["seed"]): bool(r["success"]) if outcome is None else r["outcome"] == outcome for r in rows}


def setting_of(run: RunResults) -> str | None:
    """'cameras' when the cell's policy observed images, 'object state' when it observed the simulator's
    object state (its export's ``obs_spec``, recorded in meta.json); None when the meta does not say."""
    spec = (run.meta.get("policy_config") or {}).get("obs_spec") or {}
    if any(k in spec for k in keys.CAMERA_KEYS.values()):
        return "cameras"
    return "object state" if keys.OBJECT_STATE in spec else None


def _rate(n: int, k: int) -> str:
    """'31/50 = 62% [48, 74]' (Wilson 95 %)."""
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {100 * k / n:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def _failures(run: RunResults) -> str:
    """How a cell's failed episodes ended: 'time-out 19, broken tip 2' (``keys.OUTCOMES`` order)."""
    counts = outcome_counts([r for r in run.rows if not r["success"]])
    return ", ".join(f"{o} {n}" for o, n in counts.items()) or "none"


def pairs(runs: list[RunResults]) -> tuple[dict[tuple[str, str], dict[str, RunResults]], list[str]]:
    """{(task, method): {setting: cell}} and the problems: a cell whose setting is unknown, two cells of one
    task, method and setting."""
    out: dict[tuple[str, str], dict[str, RunResults]] = {}
    problems = []
    for r in runs:
        setting = setting_of(r)
        if setting is None:
            problems.append(f"{r.root}: meta.json does not say what the policy observed (policy_config.obs_spec)")
            continue
        cell = out.setdefault((r.task, r.method), {})
        if setting in cell:
            problems.append(f"{r.root}: a second {setting} cell of {r.task}/{r.method} (also {cell[setting].root})")
            continue
        cell[setting] = r
    return out, problems


def compare_table(runs: list[RunResults], problems: list[str]) -> str:
    """One row per task and method with a cell from cameras and one from object state on the same worlds:
    each one's success (Wilson 95 %), the worlds only one of them succeeded on, McNemar's exact p, and how the
    camera cell's failures ended; then the seeds line and the problems met."""
    found, probs = pairs(runs)
    lines = ["| Task | Method | From cameras | From object state | Worlds won only from cameras / only from "
             "object state (McNemar p) | Cameras' failures |", "|---|---|---|---|---|---|"]
    def order(task_method: tuple[str, str]) -> tuple[int, int]:      # the paper's task order, then METHODS'
        task, method = task_method
        return (keys.ALL_TASKS.index(task) if task in keys.ALL_TASKS else 99,
                METHODS.index(method) if method in METHODS else 99)

    for (task, method), cell in sorted(found.items(), key=lambda kv: order(kv[0])):
        if set(cell) != set(SETTINGS):
            probs.append(f"{task}/{method}: only a cell from {next(iter(cell))} (no pair)")
            continue
        cam, obj = cell["cameras"], cell["object state"]
        try:
            t = mcnemar(events(cam.rows), events(obj.rows))
        except ValueError as e:
            probs.append(f"{task}/{method}: {e}")
            continue
        lines.append(f"| {TASK_LABELS.get(task, task)} | {METHOD_LABELS.get(method, method)} | "
                     f"{_rate(t['seeds'], t['a_events'])} | {_rate(t['seeds'], t['b_events'])} | "
                     f"{t['a_only']} / {t['b_only']} (p = {t['mcnemar_exact_p']:.2g}) | {_failures(cam)} |")
    md = ["\n".join(lines), "", seeds_line(runs), ""]
    probs = problems + probs
    if probs:
        md += ["Missing or partial results:", ""] + [f"- {p}" for p in probs] + [""]
    return "\n".join(md)
