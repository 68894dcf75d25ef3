"""A task's MuJoCo model: loading its MJCF file and checking its joint layout.

Tasks ship their MJCF as package data and index ``qpos`` / ``qvel`` by constants; these
helpers load the model at a timestep and check the constants against it::

    def make_model(timestep: float = 0.01) -> mujoco.MjModel:
        return rd.package_model("riskdr_my_task", "my_task.xml", timestep)

    rd.check_joints(make_model(), ("x", "y", "yaw"), nu=2, what="my_task")
"""

from __future__ import annotations

from collections.abc import Sequence
from importlib import resources
from typing import Any


def package_model(package: str, filename: str, timestep: float = 0.01) -> Any:
    """A fresh ``mujoco.MjModel`` from the MJCF file ``filename`` of ``package``.

    ``opt.timestep = timestep``; every other option is the file's.

    Raises:
      ValueError: a timestep that is not positive.
      FileNotFoundError: no such file in the package.
    """
    import mujoco

    timestep = float(timestep)
    if not timestep > 0.0:
        raise ValueError(f"timestep must be positive, got {timestep}")
    xml = resources.files(package).joinpath(filename).read_text()
    model = mujoco.MjModel.from_xml_string(xml)
    model.opt.timestep = timestep
    return model


def check_joints(model: Any, joints: Sequence[str], *, nu: int, what: str = "task") -> None:
    """Check that ``joints`` are the model's one-DOF joints at ``qpos = qvel`` index 0, 1, ...

    That is: joint ``joints[i]`` starts at ``qpos[i]``, ``nq = nv = len(joints)`` and the
    model has ``nu`` actuators (slide and hinge joints only; no free or ball joint).

    Raises:
      AssertionError: ``unexpected <what> layout: ...`` (the model and the task's constants
        disagree); an unknown joint name counts as a wrong address.
    """
    import mujoco

    adr = []
    for joint in joints:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        adr.append(int(model.jnt_qposadr[jid]) if jid >= 0 else -1)
    n = len(joints)
    if adr != list(range(n)) or model.nq != n or model.nv != n or model.nu != nu:
        raise AssertionError(f"unexpected {what} layout: qposadr {adr}, nq {model.nq}")
