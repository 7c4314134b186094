"""Control: the extremum seeking law, objective, safety envelope, arm interface, CMA-ES."""

# the controllers a trial can run: the paper's ESC; the ESC with the spiral search on a stall
# (control.search, beyond the paper); the paper's CMA-ES baseline (control.cma_baseline)
CONTROLLERS = ("esc", "esc-search", "cma")
