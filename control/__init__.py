"""Control: the extremum seeking law, objective, safety envelope, arm interface, CMA-ES."""

if __name__ != "estac.control":
    raise ImportError("import estac.control: control/ is not a top-level package")
