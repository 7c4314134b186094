"""The bottom layer every other package builds on: device base, camera interface, geometry,
strain thresholds, the recording format and the registries (docs/architecture.md)."""

if __name__ != "estac.core":
    raise ImportError("import estac.core: core/ is not a top-level package")
