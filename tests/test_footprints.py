"""The 2D fallback page's scene (``riskdr view`` without viser): top-down footprints."""

from __future__ import annotations

import mujoco

from riskdr_core.tools.footprints import Scene

MODEL = """<mujoco>
  <asset><material name="teal" rgba="0 0.5 0.5 1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1"/>
    <body pos="0 0 0.1"><freejoint/>
      <geom name="sphere" type="sphere" size="0.02" rgba="1 0 0 1"/>
      <geom name="ellipsoid" type="ellipsoid" size="0.03 0.02 0.01" pos="0.2 0 0"
            material="teal"/>
      <geom name="box" type="box" size="0.01 0.02 0.03" pos="0.4 0 0" rgba="0 0 1 0.5"/>
      <geom name="hidden" type="box" size="0.01 0.01 0.01" group="3"/>
      <geom name="clear" type="sphere" size="0.01" rgba="1 1 1 0"/>
    </body>
  </worldbody>
</mujoco>"""


def test_2d_fallback_scene_draws_the_same_colours():
    """The 2D page colours geoms as the 3D scene does: a geom with an untextured material
    and the default rgba in the material's colour; hidden and clear geoms are not drawn."""
    m = mujoco.MjModel.from_xml_string(MODEL)
    scene = Scene(m)
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in scene.geoms}
    assert names == {"sphere", "ellipsoid", "box"}
    ellipsoid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ellipsoid")
    assert scene.rgba[ellipsoid] == [0.0, 0.5, 0.5, 1.0]
    assert {tuple(f["rgba"]) for f in scene.footprints(m.qpos0.copy())} == {
        (0.0, 0.5, 0.5, 1.0), (1.0, 0.0, 0.0, 1.0), (0.0, 0.0, 1.0, 0.5)}
