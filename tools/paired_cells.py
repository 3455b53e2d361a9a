"""Compare two evaluation cells episode by episode (the same world seeds): outcome agreement and McNemar's
exact test on the discordant seeds. Prints JSON.

    python tools/paired_cells.py RESULTS_A RESULTS_B     # folders holding episodes.csv (admitdiff eval --out)
    python tools/paired_cells.py A B --outcome "broken tip"   # the event compared: an episode's outcome

The event compared is success by default; ``--outcome NAME`` compares the episodes that ended with that
outcome instead (``keys.OUTCOMES``: time-out, broken tip, jam, ...; the ``outcome`` column of episodes.csv).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from scipy.stats import binomtest

from admitdiff import keys
from admitdiff.evaluation.results import read_episodes_csv


def _events(cell: Path, outcome: str | None) -> dict[int, bool]:
    """seed -> whether the episode had the event (success, or ended with ``outcome``)."""
    rows = read_episodes_csv(cell / "episodes.csv")
    if outcome is not None and any(not r.get("outcome") for r in rows):
        raise SystemExit(f"{cell}: episodes.csv records no outcome for some episodes (written before outcomes)")
    return {r["seed"]: bool(r["success"]) if outcome is None else r["outcome"] == outcome for r in rows}


def paired(a: Path, b: Path, outcome: str | None = None) -> dict:
    """McNemar's exact test of the event in ``a`` against ``b`` (the binomial test on the discordant seeds)."""
    ra, rb = _events(a, outcome), _events(b, outcome)
    if set(ra) != set(rb):
        raise SystemExit(f"the cells ran different seeds: {sorted(set(ra) ^ set(rb))}")
    a_only = sum(ra[s] and not rb[s] for s in ra)
    b_only = sum(rb[s] and not ra[s] for s in ra)
    n = a_only + b_only
    p = binomtest(a_only, n, 0.5).pvalue if n else 1.0
    return {"a": str(a), "b": str(b), "event": outcome or "success", "seeds": len(ra), "a_events": sum(ra.values()),
            "b_events": sum(rb.values()), "same_outcome": len(ra) - n, "a_only": a_only, "b_only": b_only,
            "mcnemar_exact_p": float(f"{float(p):.4g}")}   # 4 significant digits: 27 to 0 is 1.49e-08, not 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--outcome", default=None, choices=[o for o in keys.OUTCOMES if o != "success"],
                    help="compare the episodes that ended with this outcome (default: success)")
    args = ap.parse_args()
    print(json.dumps(paired(args.a, args.b, args.outcome)))


if __name__ == "__main__":
    main()
