"""Models of the physical world: the object catalogue, the MuJoCo scene, simulated devices."""
