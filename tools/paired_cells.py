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

from admitdiff import keys
from admitdiff.evaluation.compare import mcnemar
from admitdiff.evaluation.results import read_episodes_csv


def _events(cell: Path, outcome: str | None) -> dict[int, bool]:
    """seed -> whether the episode had the event (success, or ended with ``outcome``)."""
    rows = read_episodes_csv(cell / "episodes.csv")
    if outcome is not None and any(not r.get("outcome") for r in rows):
        raise SystemExit(f"{cell}: episodes.csv records no outcome for some episodes (written before outcomes)")
    return {r["seed"]: bool(r["success"]) if outcome is None else r["outcome"] == outcome for r in rows}


def paired(a: Path, b: Path, outcome: str | None = None) -> dict:
    """McNemar's exact test of the event in ``a`` against ``b`` (:func:`admitdiff.evaluation.compare.mcnemar`)."""
    try:
        test = mcnemar(_events(a, outcome), _events(b, outcome))
    except ValueError as e:
        raise SystemExit(str(e)) from None
    return {"a": str(a), "b": str(b), "event": outcome or "success", **test}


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
