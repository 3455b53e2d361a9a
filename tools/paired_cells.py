"""Compare two evaluation cells episode by episode (the same world seeds): outcome agreement and McNemar's
exact test on the discordant seeds. Prints JSON.

    python tools/paired_cells.py RESULTS_A RESULTS_B     # folders holding episodes.csv (admitdiff eval --out)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from scipy.stats import binomtest

from admitdiff.evaluation.results import read_episodes_csv


def paired(a: Path, b: Path) -> dict:
    ra = {r["seed"]: bool(r["success"]) for r in read_episodes_csv(a / "episodes.csv")}
    rb = {r["seed"]: bool(r["success"]) for r in read_episodes_csv(b / "episodes.csv")}
    if set(ra) != set(rb):
        raise SystemExit(f"the cells ran different seeds: {sorted(set(ra) ^ set(rb))}")
    a_only = sum(ra[s] and not rb[s] for s in ra)
    b_only = sum(rb[s] and not ra[s] for s in ra)
    n = a_only + b_only
    p = binomtest(a_only, n, 0.5).pvalue if n else 1.0   # McNemar's exact test = binomial on the discordant
    return {"a": str(a), "b": str(b), "seeds": len(ra), "a_successes": sum(ra.values()),
            "b_successes": sum(rb.values()), "same_outcome": len(ra) - n, "a_only": a_only, "b_only": b_only,
            "mcnemar_exact_p": round(float(p), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args()
    print(json.dumps(paired(args.a, args.b)))


if __name__ == "__main__":
    main()
