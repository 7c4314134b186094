"""``estac-bench NAME [--json]``: benchmarks that print figures against a named baseline.

Example::

    estac-bench tracker --json

Each benchmark lives in ``pipeline/benchmarks/<module>.py`` and is imported only when run,
so one benchmark's heavy dependencies never slow another.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence

from estac.pipeline.cli import add_common_arguments, run_tool

# benchmark name -> module in pipeline.benchmarks
BENCHMARKS: dict[str, str] = {
    "tracker": "tracker",
    "gelsight-decode": "gelsight_decode",
    "esc": "esc",
    "sim": "sim",
    "camera": "camera",
}


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="estac-bench", description=__doc__.split("\n")[0])
    add_common_arguments(parser)
    sub = parser.add_subparsers(dest="benchmark", required=True, metavar="NAME")
    for name, module_name in BENCHMARKS.items():
        try:
            module = importlib.import_module(f"estac.pipeline.benchmarks.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"estac.pipeline.benchmarks.{module_name}":
                raise
            continue  # not written yet
        doc = (module.__doc__ or name).strip().split("\n")[0]
        bench_parser = sub.add_parser(name, help=doc, description=module.__doc__)
        add_common_arguments(bench_parser)
        bench_parser.add_argument("--json", action="store_true", help="print one JSON object")
        module.add_arguments(bench_parser)
        bench_parser.set_defaults(run=module.run)
    return parser


def _print_figures(figures: dict[str, object]) -> None:
    width = max(len(key) for key in figures)
    for key, value in figures.items():
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {text}")


def _body(args: argparse.Namespace) -> int:
    figures = args.run(args)
    if args.json:
        json.dump(figures, sys.stdout)
        sys.stdout.write("\n")
    else:
        _print_figures(figures)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool("estac-bench", _build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
