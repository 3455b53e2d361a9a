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
from admitdiff.evaluation.compare import events, mcnemar
from admitdiff.evaluation.results import read_episodes_csv


def paired(a: Path, b: Path, outcome: str | None = None) -> dict:
    """McNemar's exact test of the event in ``a`` against ``b`` (:func:`admitdiff.evaluation.compare.mcnemar`)."""
    try:
        test = mcnemar(*(events(read_episodes_csv(c / "episodes.csv"), outcome) for c in (a, b)))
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
