"""Orchestration and the command-line tools: the pipeline, benchmarks, replay, experiments."""

if __name__ != "estac.pipeline":
    raise ImportError("import estac.pipeline: pipeline/ is not a top-level package")
