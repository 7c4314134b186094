"""Benchmarks behind ``estac-bench NAME``: each module has ``add_arguments(parser)`` and
``run(args) -> dict`` returning the figures it prints (and, with ``--json``, emits)."""
