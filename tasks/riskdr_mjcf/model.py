"""The task's MuJoCo model: its file, its hash, and its named elements.

:func:`load_model` reads an MJCF file once: every problem (no such file, not a file, XML
that MuJoCo refuses) is a :class:`~riskdr_core.ConfigError` of one line, with MuJoCo's own
parse message and its line number. :class:`Names` resolves the names cost terms, initial
ranges and the failure region use; an unknown name lists the model's names of that kind.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
from dataclasses import dataclass
from pathlib import Path

import mujoco

from riskdr_core import ConfigError
from riskdr_mjcf.kinematics import Frame

PREFIX = "mjcf task"
PLURAL = {"body": "bodies"}

# element kind -> MuJoCo object type and the count attribute of MjModel
OBJECTS = {"body": (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
           "site": (mujoco.mjtObj.mjOBJ_SITE, "nsite"),
           "joint": (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
           "actuator": (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"),
           "geom": (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
           "camera": (mujoco.mjtObj.mjOBJ_CAMERA, "ncam"),
           "key": (mujoco.mjtObj.mjOBJ_KEY, "nkey")}


def fail(message: str) -> ConfigError:
    """A one-line :class:`ConfigError` of the mjcf task (newlines folded)."""
    return ConfigError(f"{PREFIX}: " + " ".join(message.split()))


def sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes (hex)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class ModelFile:
    """An MJCF file, compiled once: ``make_model(timestep)`` copies the compiled model."""

    path: Path
    sha256: str
    model: mujoco.MjModel

    def make_model(self, timestep: float = 0.01) -> mujoco.MjModel:
        """A fresh copy of the model with ``opt.timestep = timestep`` (everything else as
        the file says)."""
        timestep = float(timestep)
        if not timestep > 0.0:
            raise ValueError(f"timestep must be positive, got {timestep}")
        out = copy.copy(self.model)
        out.opt.timestep = timestep
        return out


def resolve_path(model: str | Path, base: Path | None = None) -> Path:
    """The absolute path of ``model``: as given when absolute, else against ``base``
    (default: the current directory). ``~`` is expanded."""
    p = Path(model).expanduser()
    if not p.is_absolute():
        p = (base or Path.cwd()) / p
    return p.resolve()


def load_model(model: str | Path, base: Path | None = None, pin: str | None = None
               ) -> ModelFile:
    """Compile the MJCF file ``model`` (relative paths against ``base``, default the
    current directory).

    Raises:
      ConfigError: one line: no such file, a directory, unreadable, MuJoCo's parse or
        compile error (with its line), or a file whose SHA-256 is not ``pin``.
    """
    path = resolve_path(model, base)
    if not path.exists():
        looked = f" (looked for {path})" if str(path) != str(model) else ""
        raise fail(f"model file {str(model)!r} not found{looked}")
    if not path.is_file():
        raise fail(f"model {str(model)!r} is not a file ({path})")
    try:
        digest = sha256(path)
    except OSError as exc:
        raise fail(f"model file {str(path)!r} cannot be read: {exc.strerror or exc}") from None
    if pin is not None and digest != pin.lower():
        raise fail(f"model file {str(path)!r} has SHA-256 {digest}, not the model_sha256 "
                   f"{pin} the config pins (the file changed)")
    try:
        compiled = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        text = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        raise fail(f"model file {str(path)!r}: MuJoCo cannot load it: {text}") from None
    return ModelFile(path, digest, compiled)


class Names:
    """Name lookup in one model; unknown names list what the model has."""

    def __init__(self, model: mujoco.MjModel, label: str) -> None:
        self.model = model
        self.label = label  # the file, for messages

    def names(self, kind: str) -> list[str]:
        """The model's names of ``kind`` (unnamed elements left out), in id order."""
        obj, count = OBJECTS[kind]
        out = []
        for i in range(int(getattr(self.model, count))):
            name = mujoco.mj_id2name(self.model, obj, i)
            if name:
                out.append(name)
        return out

    def listing(self, kind: str) -> str:
        names = self.names(kind)
        shown = ", ".join(names[:40]) + (f", ... ({len(names)} in all)" if len(names) > 40
                                         else "")
        plural = PLURAL.get(kind, kind + "s")
        return f"its {plural}: {shown}" if names else f"it has no named {plural}"

    def id(self, kind: str, name: str, where: str) -> int:
        """The id of the ``kind`` named ``name``.

        Raises:
          ConfigError: ``<where> 'name': no <kind> of that name in <file>; its <kind>s: ...``
            (with the closest name, if one is close).
        """
        obj, _ = OBJECTS[kind]
        i = mujoco.mj_name2id(self.model, obj, name)
        if i < 0:
            close = difflib.get_close_matches(name, self.names(kind), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise fail(f"{where} {name!r}: no {kind} of that name in {self.label}{hint}; "
                       f"{self.listing(kind)}")
        return i

    def frame(self, kind: str, name: str, where: str) -> Frame:
        """A body's or a site's frame."""
        return Frame(kind, self.id(kind, name, where), name)

    def joint(self, name: str, where: str, types: tuple[int, ...] = ()) -> int:
        """A joint's id; ``types``, if given, are the joint types allowed."""
        j = self.id("joint", name, where)
        if types and int(self.model.jnt_type[j]) not in types:
            kind = mujoco.mjtJoint(int(self.model.jnt_type[j])).name.removeprefix("mjJNT_")
            allowed = " or ".join(mujoco.mjtJoint(t).name.removeprefix("mjJNT_").lower()
                                  for t in types)
            raise fail(f"{where} {name!r} is a {kind.lower()} joint; this needs a {allowed} "
                       "joint")
        return j


__all__ = ["OBJECTS", "ModelFile", "Names", "fail", "load_model", "resolve_path", "sha256"]
