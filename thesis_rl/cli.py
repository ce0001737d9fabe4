"""The ``thesis-rl`` command line."""

from __future__ import annotations

import argparse
import sys

from .paths import PROFILES


def _figures(args: argparse.Namespace) -> int:
    from . import figures

    if args.list:
        for spec in figures.FIGURES:
            print(spec.slug)
        return 0
    try:
        return figures.run_batch(
            profile=args.profile, only=args.only, keep_going=args.keep_going, seed=args.seed
        )
    except (KeyError, ValueError) as exc:
        print(f"thesis-rl figures: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests)."""
    parser = argparse.ArgumentParser(prog="thesis-rl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    fig = sub.add_parser(
        "figures", help="execute every chapter notebook and regenerate the figures"
    )
    fig.add_argument(
        "--profile", choices=PROFILES, default="quick", help="run budget (default quick)"
    )
    fig.add_argument(
        "--only", nargs="+", metavar="SLUG", help="only the notebooks making these figures"
    )
    fig.add_argument(
        "--keep-going", action="store_true", help="run the other notebooks after a failure"
    )
    fig.add_argument(
        "--seed", type=int, default=None, help="override each notebook's SEED parameter"
    )
    fig.add_argument("--list", action="store_true", help="print every figure slug, one per line")
    fig.set_defaults(func=_figures)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``thesis-rl`` console script."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
