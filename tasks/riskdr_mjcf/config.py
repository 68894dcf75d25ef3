"""The ``mjcf`` task's config (``[task.config]``), validated by pydantic.

Everything the task is: the model file, the cost terms (each optionally an error with a
unit and a goal bound), the failure region, the initial-state ranges, the camera::

    [task]
    name = "mjcf"
    [task.config]
    model = "arm.xml"                   # relative: to this file's folder
    terminal_weight = 1.0

    [task.config.cost.reach]            # a table of named terms (or a list [[...cost]])
    kind = "distance"
    sites = ["fingertip", "target"]
    weight = 10.0
    error = { name = "reach", unit = "m", goal = 0.01 }

    [task.config.initial.ranges]
    shoulder = [-1.0, 1.0]

Checks that need the model itself (names, joint types, sizes) run when the task is built
(:mod:`riskdr_mjcf.task`); these models check the shape of the input alone. Every error is
one line naming the field.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from riskdr_core import PluginConfig, path_field

KINDS = ("position", "orientation", "yaw", "joint", "velocity", "effort", "distance")
"""The cost term kinds (``kind = ...``)."""

NORMS = ("quadratic", "l2", "l1", "smooth_l2")
"""How a term's residual ``r`` becomes a cost: ``Σ r²``, ``|r|``, ``Σ |r|``,
``sqrt(Σ r² + δ²) − δ``."""

Kind = Literal["position", "orientation", "yaw", "joint", "velocity", "effort", "distance"]
Norm = Literal["quadratic", "l2", "l1", "smooth_l2"]

# what each kind reads from the model, and the keys it takes besides the common ones
ELEMENT_KEYS = ("site", "body", "sites", "bodies", "joints", "actuators")
COMMON_KEYS = ("kind", "name", "weight", "norm", "delta", "terminal", "error")
TAKES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # kind: (element keys, exactly one of which is given (or none for effort), other keys)
    "position": (("site", "body"), ("target", "dims")),
    "orientation": (("site", "body"), ("target",)),
    "yaw": (("site", "body"), ("target", "axis")),
    "joint": (("joints",), ("target", "wrap")),
    "velocity": (("site", "body", "joints"), ("target", "dims")),
    "effort": (("actuators",), ("target",)),
    "distance": (("sites", "bodies"), ("target",)),
}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ErrorDecl(_Strict):
    """A term named as a task error: the metrics, ``trials.csv`` columns
    (``final_<name>_error``), curves and figures report it."""

    name: str = Field(description="error name (a Python identifier): final_<name>_error")
    unit: str | None = Field(None, description="unit shown in tables (default: the term's "
                                               "natural unit, e.g. m, rad, m/s)")
    goal: float | None = Field(None, gt=0, description="goal region: this error below it "
                                                       "(every error with a goal must be)")
    description: str = Field("", description="one line on what it measures")

    @field_validator("name")
    @classmethod
    def _identifier(cls, v: str) -> str:
        if not v.isidentifier():
            raise ValueError(f"{v!r} is not a Python identifier (it names columns such as "
                             "final_<name>_error)")
        return v


class CostTerm(_Strict):
    """One cost term: a residual ``r`` of the state (or the control) and its weighted norm.

    Kinds and what they read:

    * ``position``: a ``site`` or ``body`` origin's world position minus ``target``
      ``[x, y, z]`` (``dims`` picks coordinates, e.g. ``[0, 2]``);
    * ``orientation``: the geodesic angle between a ``site`` or ``body`` frame and the
      ``target`` quaternion ``[w, x, y, z]``;
    * ``yaw``: a planar frame's rotation angle about ``axis`` (default ``[0, 0, 1]``) minus
      ``target`` [rad], wrapped into ``(-pi, pi]``;
    * ``joint``: ``joints``' positions minus ``target`` (one number or one per joint;
      ``wrap = true`` wraps hinge angles);
    * ``velocity``: ``joints``' velocities, or a ``site`` / ``body`` origin's world linear
      velocity, minus ``target`` (default 0);
    * ``effort``: the controls of ``actuators`` (default all) minus ``target`` (default 0);
      running cost only;
    * ``distance``: the distance between two ``sites`` (or two ``bodies``' origins) minus
      ``target`` (default 0).
    """

    kind: Kind = Field(description="what the term measures: " + ", ".join(KINDS))
    name: str | None = Field(None, description="the term's name (default <kind><index>); "
                                               "the key of a [cost.<name>] table")
    site: str | None = Field(None, description="a site of the model")
    body: str | None = Field(None, description="a body of the model (its frame origin)")
    sites: tuple[str, str] | None = Field(None, description="two sites (distance)")
    bodies: tuple[str, str] | None = Field(None, description="two bodies (distance)")
    joints: tuple[str, ...] | None = Field(None, min_length=1,
                                           description="hinge or slide joints")
    actuators: tuple[str, ...] | None = Field(None, min_length=1,
                                              description="actuators (effort; default all)")
    target: float | tuple[float, ...] | None = Field(
        None, description="target value: a point [x, y, z] (position), a quaternion "
                          "[w, x, y, z] (orientation), an angle (yaw), one number or one per "
                          "element (joint, velocity, effort), a distance")
    axis: tuple[float, float, float] | None = Field(
        None, description="yaw: the rotation axis in world coordinates (default [0, 0, 1])")
    dims: tuple[int, ...] | None = Field(
        None, min_length=1, description="position / frame velocity: coordinates used "
                                        "(0 = x, 1 = y, 2 = z; default all)")
    wrap: bool | None = Field(None, description="joint: wrap hinge residuals into (-pi, pi] "
                                                "(default false)")
    weight: float = Field(1.0, ge=0.0, description="weight (a traced param)")
    norm: Norm = Field("quadratic", description="quadratic (Σ r²), l2 (|r|), l1 (Σ |r|) or "
                                                "smooth_l2 (sqrt(Σ r² + δ²) − δ)")
    delta: float = Field(0.01, gt=0.0, description="δ of smooth_l2 (a traced param)")
    terminal: bool | None = Field(None, description="counted in the terminal cost (default "
                                                    "true; effort: never)")
    error: ErrorDecl | None = Field(
        None, description="name this term's residual size as a task error: a name or "
                          "{name, unit, goal, description}")

    @field_validator("error", mode="before")
    @classmethod
    def _error_name(cls, v: Any) -> Any:
        return {"name": v} if isinstance(v, str) else v

    @model_validator(mode="after")
    def _keys_fit_the_kind(self) -> CostTerm:
        try:
            return self._check()
        except ValueError as exc:
            if self.name is None:
                raise
            raise ValueError(f"term {self.name!r}: {exc}") from None

    def _check(self) -> CostTerm:
        kind = self.kind
        elements, others = TAKES[kind]
        given = set(self.model_fields_set)
        allowed = set(COMMON_KEYS) | set(elements) | set(others)
        extra = sorted(given - allowed)
        if extra:
            raise ValueError(f"kind {kind!r} takes no {', '.join(map(repr, extra))} (it "
                             f"takes {', '.join(elements + others)} and "
                             f"{', '.join(COMMON_KEYS[1:])})")
        named = [k for k in elements if getattr(self, k) is not None]
        if kind == "effort":
            if self.terminal:
                raise ValueError("kind 'effort' reads the controls, which the terminal cost "
                                 "does not have: leave terminal unset or false")
            if self.error is not None:
                raise ValueError("kind 'effort' cannot be an error: errors are functions of "
                                 "the state (qpos, qvel) alone")
        elif len(named) != 1:
            what = " or ".join(elements)
            got = f" (got {', '.join(named)})" if named else ""
            raise ValueError(f"kind {kind!r} needs exactly one of {what}{got}")
        self._check_target()
        if self.axis is not None and not math.fsum(a * a for a in self.axis) > 1e-12:
            raise ValueError("axis must be a non-zero vector")
        if self.dims is not None:
            if self.joints is not None:
                raise ValueError("dims selects coordinates of a site or body; not with joints")
            if any(d not in (0, 1, 2) for d in self.dims) or len(set(self.dims)) != len(
                    self.dims):
                raise ValueError(f"dims {list(self.dims)} must be distinct coordinates among "
                                 "0 (x), 1 (y), 2 (z)")
        return self

    def _check_target(self) -> None:
        t, kind = self.target, self.kind
        if kind in ("position", "orientation") and t is None:
            want = "a point [x, y, z]" if kind == "position" else "a quaternion [w, x, y, z]"
            raise ValueError(f"kind {kind!r} needs a target: {want}")
        if kind == "position" and (isinstance(t, float) or len(t) != 3):
            raise ValueError(f"position target must be a point [x, y, z], got {t!r}")
        if kind == "orientation":
            if isinstance(t, float) or len(t) != 4:
                raise ValueError(f"orientation target must be a quaternion [w, x, y, z], got "
                                 f"{t!r}")
            if not math.fsum(x * x for x in t) > 1e-12:
                raise ValueError("orientation target must be a non-zero quaternion")
        if kind in ("yaw", "distance") and t is not None and not isinstance(t, float):
            raise ValueError(f"{kind} target must be one number, got {list(t)}")
        if kind in ("joint", "velocity", "effort") and isinstance(t, tuple):
            n = {"joint": self.joints, "effort": self.actuators}.get(kind)
            if kind == "velocity":
                n = self.joints if self.joints is not None else (
                    self.dims if self.dims is not None else (0, 1, 2))
            if n is not None and len(t) != len(n):
                what = {"joint": "joints", "effort": "actuators"}.get(kind, "components")
                if kind == "velocity" and self.joints is not None:
                    what = "joints"
                raise ValueError(f"{kind} target has {len(t)} numbers for {len(n)} {what}: "
                                 "give one number or one per element")

    @property
    def in_terminal(self) -> bool:
        """Whether the term counts in the terminal cost."""
        return self.kind != "effort" and self.terminal is not False

    @property
    def error_decl(self) -> ErrorDecl | None:
        """The term's error declaration (``error = "name"`` is one without a goal)."""
        return self.error


class InitialConfig(_Strict):
    """Initial states: the model's ``qpos0`` (or a keyframe), with joints drawn uniformly
    from ranges, optionally redrawn while in contact."""

    keyframe: str | None = Field(None, description="start from this keyframe of the model "
                                                   "(default: qpos0, zero velocity)")
    ranges: dict[str, tuple[float, float]] = Field(
        default_factory=dict, description="hinge / slide joint -> [low, high]: its initial "
                                          "position ~ U(low, high)")
    reject_contact: bool = Field(False, description="redraw starts with a contact deeper "
                                                    "than max_depth")
    max_depth: float = Field(1e-4, ge=0.0, le=0.01,
                             description="deepest contact a start may have [m]")
    tries: int = Field(64, ge=1, le=4096, description="candidate starts drawn per seed "
                                                      "(the first without contact is used)")

    @field_validator("ranges")
    @classmethod
    def _ordered(cls, v: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
        for joint, (low, high) in v.items():
            if high < low:
                raise ValueError(f"{joint}: [low, high] = [{low}, {high}] needs low <= high")
        return v


class MjcfConfig(PluginConfig):
    """The ``mjcf`` task: a MuJoCo model file and a declarative cost.

    Cost weights, targets and ``terminal_weight`` are traced params (changing them never
    recompiles); the rest is static.
    """

    model: str | None = path_field(
        None, description="path of the MJCF file (relative: to the folder of the run or "
                          "study file that gives it; on the command line, to the current "
                          "directory); none: the bundled two-link arm (reach.xml) with its "
                          "cost, initial ranges and camera as defaults")
    model_sha256: str | None = Field(
        None, pattern=r"^[0-9a-fA-F]{64}$",
        description="pin the model file: its SHA-256 must be this (a study records "
                    "the file's SHA-256 either way)")
    cost: tuple[CostTerm, ...] | None = Field(
        None, description="cost terms: a list, or a table of named terms (required with a "
                          "model of your own)")
    terminal_weight: float = Field(1.0, ge=0.0, description="terminal cost = terminal_weight "
                                                            "* the terminal terms at x_H")
    failure: dict[str, float] = Field(
        default_factory=dict, description="failure region: error name -> bound; a trial "
                                          "whose error exceeds it has failed")
    initial: InitialConfig = Field(default_factory=InitialConfig,
                                   description="initial-state ranges and contact rejection")
    camera: str | None = Field(None, description="camera of the videos (default: the "
                                                 "model's first camera, if any)")
    trace: tuple[str, ...] = Field((), description="bodies or sites riskdr view draws "
                                                   "(default: every body)")

    @field_validator("cost", mode="wrap")
    @classmethod
    def _named_table(cls, v: Any, handler: Any) -> Any:
        """A table of named terms becomes the list, each with its name; its errors keep
        the terms' names (``cost.reach.weight``, not ``cost.0.weight``)."""
        if not isinstance(v, dict):
            return handler(v)
        out = []
        for name, term in v.items():
            if not isinstance(term, dict):
                raise ValueError(f"cost.{name} must be a table of the term's keys, got "
                                 f"{term!r}")
            if "name" in term and term["name"] != name:
                raise ValueError(f"cost.{name} has name {term['name']!r}: the table's key "
                                 "is its name")
            out.append({**term, "name": name})
        try:
            return handler(out)
        except ValidationError as exc:
            names = list(v)
            raise ValidationError.from_exception_data(exc.title, [
                {"type": e["type"], "input": e["input"], "ctx": e.get("ctx") or {},
                 "loc": tuple(names[p] if i == 0 and isinstance(p, int) else p
                              for i, p in enumerate(e["loc"]))}
                for e in exc.errors()]) from None

    @field_validator("cost")
    @classmethod
    def _terms(cls, v: tuple[CostTerm, ...] | None) -> tuple[CostTerm, ...] | None:
        if v is None:
            return v
        if not v:
            raise ValueError("give at least one cost term (kinds: " + ", ".join(KINDS) + ")")
        names = [t.name for t in v if t.name is not None]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"two terms are named {twice[0]!r}")
        errors = [t.error_decl.name for t in v if t.error_decl is not None]
        twice = sorted({n for n in errors if errors.count(n) > 1})
        if twice:
            raise ValueError(f"two terms declare the error {twice[0]!r}")
        return v

    @field_validator("failure")
    @classmethod
    def _bounds(cls, v: dict[str, float]) -> dict[str, float]:
        for name, bound in v.items():
            if not (math.isfinite(bound) and bound > 0):
                raise ValueError(f"{name}: the bound {bound!r} must be a positive number")
        return v

    @model_validator(mode="before")
    @classmethod
    def _bundled_default(cls, data: Any) -> Any:
        """No ``model``: the bundled two-link arm (``default.toml``): its cost, initial
        ranges and camera, unless given."""
        if isinstance(data, dict) and data.get("model") is None:
            given = {k: v for k, v in data.items() if v is not None}
            return {**{k: v for k, v in bundled_defaults().items() if k != "model"}, **given}
        return data

    @model_validator(mode="after")
    def _errors_and_failure(self) -> MjcfConfig:
        if self.cost is None:  # (the bundle's when there is no model)
            raise ValueError("cost: a model of your own needs its cost terms (kinds: "
                             + ", ".join(KINDS) + ")")
        declared = [t.error_decl for t in self.cost if t.error_decl is not None]
        if not declared:
            raise ValueError("cost: no term names an error; give one term error = {name = "
                             "..., goal = ...} (errors define the goal, metrics and columns)")
        if not any(d.goal is not None for d in declared):
            raise ValueError("cost: no error has a goal; give at least one error a goal "
                             "(the goal region: every error with a goal below it)")
        names = [d.name for d in declared]
        for name, bound in self.failure.items():
            if name not in names:
                raise ValueError(f"failure.{name}: no such error; the errors are "
                                 f"{', '.join(names)}")
            goal = next(d.goal for d in declared if d.name == name)
            if goal is not None and bound <= goal:
                raise ValueError(f"failure.{name}={bound}: must exceed the error's goal "
                                 f"({goal}): the goal cannot lie in the failure region")
        return self

    @property
    def terms(self) -> tuple[CostTerm, ...]:
        """The cost terms (always given once validated)."""
        assert self.cost is not None
        return self.cost


DEFAULT_FILE = "default.toml"
"""The bundled task (package data): a two-link arm reaching a point (``reach.xml``)."""


def bundled_defaults() -> dict[str, Any]:
    """The bundled task's config (``default.toml``), its model as an absolute path."""
    import tomllib
    from importlib import resources

    root = resources.files("riskdr_mjcf")
    data = tomllib.loads(root.joinpath(DEFAULT_FILE).read_text())
    data["model"] = str(root.joinpath(data["model"]))
    return data


def model_path(config: MjcfConfig) -> str:
    """The model file of a validated config (the bundled arm's when ``model`` is unset)."""
    return config.model if config.model is not None else bundled_defaults()["model"]


__all__ = ["DEFAULT_FILE", "KINDS", "NORMS", "CostTerm", "ErrorDecl", "InitialConfig", "MjcfConfig",
           "bundled_defaults", "model_path"]
