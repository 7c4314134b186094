"""``estac-assets scene``: the twin's scene as an MJCF file that MuJoCo loads and steps alone."""

from __future__ import annotations

import mujoco
import numpy as np

from estac.models.catalogue import get_object
from estac.models.world import SimWorld
from estac.pipeline import assets as assets_cli


def test_the_written_scene_is_the_twin_and_steps(tmp_path, capsys) -> None:
    out = tmp_path / "L4" / "scene.xml"
    assert assets_cli.main(["scene", "L4", "--mjcf", str(out)]) == 0
    assert "python -m mujoco.viewer --mjcf" in capsys.readouterr().out
    loaded = mujoco.MjModel.from_xml_path(str(out))
    twin = SimWorld(get_object("L4")).model
    for count in ("nbody", "ngeom", "njnt", "nmesh", "nmeshvert"):
        assert getattr(loaded, count) == getattr(twin, count), count
    np.testing.assert_allclose(loaded.body_mass, twin.body_mass, rtol=1e-5)
    np.testing.assert_allclose(loaded.jnt_stiffness, twin.jnt_stiffness, rtol=1e-6)
    data = mujoco.MjData(loaded)
    mujoco.mj_step(loaded, data, 500)  # half a second: the held part settles in the pads
    assert data.time > 0.49 and np.all(np.isfinite(data.qpos))


def test_scene_needs_an_object_and_an_output(tmp_path, capsys) -> None:
    assert assets_cli.main(["scene", "--mjcf", str(tmp_path / "x.xml")]) == 2
    assert "give an object id or --object-file" in capsys.readouterr().err
    assert assets_cli.main(["scene", "nonesuch", "--mjcf", str(tmp_path / "x.xml")]) == 2
    assert not (tmp_path / "x.xml").exists()
