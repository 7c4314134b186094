"""Orchestration and the command-line tools: the pipeline, benchmarks, replay, experiments."""
