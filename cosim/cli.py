"""Command line ``softarm``: ``build``, ``bench``, ... (``softarm -h`` lists them)."""

from __future__ import annotations

import argparse

from . import bench, build, openloop


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="softarm", description="softarm-cosim tools")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build FMUs from components/fmus into fmus/")
    build.add_arguments(p)
    p.set_defaults(func=build.run)
    p = sub.add_parser("openloop", help="run the plant FMU open loop; CSV and plot")
    openloop.add_arguments(p)
    p.set_defaults(func=openloop.run)
    p = sub.add_parser("bench", help="benchmark the model and the FMUs (prints figures)")
    bench.add_arguments(p)
    p.set_defaults(func=bench.run)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
