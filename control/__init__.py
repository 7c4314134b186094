"""Control: the extremum seeking law, objective, safety envelope, arm interface, CMA-ES."""
