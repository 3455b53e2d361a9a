"""The `admitdiff` command. This is the only module that wires the layers together."""

from __future__ import annotations

import argparse
import sys


def _cmd_assets(args: argparse.Namespace) -> int:
    from admitdiff.sim.assets import ensure_assets

    models = ensure_assets(quiet=args.quiet, force=args.force)
    if not args.quiet:
        print(f"UR5e:      {models.ur5e_xml}\nLEAP Hand: {models.leap_xml}")
    return 0


def _cmd_check_sim(args: argparse.Namespace) -> int:
    import json

    from admitdiff.sim.check import check_sim

    seconds = 0.2 if args.smoke else args.seconds
    report = check_sim(args.out, seconds=seconds, image_size=args.image_size, n_frames=3 if args.smoke else 20)
    print(json.dumps(report, indent=2))
    return 0 if not report["mujoco_warnings"] else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="admitdiff", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("assets", help="download (once) and extract the UR5e + LEAP Hand models into the user cache")
    a.add_argument("--force", action="store_true", help="re-download and re-extract")
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=_cmd_assets)

    c = sub.add_parser("check-sim", help="build the UR5e + LEAP scene, step it, render both cameras, print rates and the F/T at rest")
    c.add_argument("--out", default="outputs/check-sim", help="folder for the PNGs and check_sim.json")
    c.add_argument("--seconds", type=float, default=2.0, help="sim time to step with random small targets (s)")
    c.add_argument("--image-size", type=int, default=96, help="square image size (px)")
    c.add_argument("--smoke", action="store_true", help="a 0.2 s run for tests")
    c.set_defaults(func=_cmd_check_sim)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
