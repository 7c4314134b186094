"""Models of the physical world: the object catalogue, the MuJoCo scene, simulated devices."""

import os

if __name__ != "estac.models":
    raise ImportError("import estac.models: models/ is not a top-level package")

# MuJoCo picks its GL backend when first imported: render headless (EGL) unless the user
# chose otherwise (e.g. MUJOCO_GL=glfw for an on-screen viewer).
os.environ.setdefault("MUJOCO_GL", "egl")
