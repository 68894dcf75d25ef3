"""Shared helpers of the mjcf tests: the example run files' task configs."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_file(example: str, name: str = "run.toml") -> dict[str, Any]:
    """The run file ``examples/<example>/<name>`` as a dict, its model path absolute (model
    paths in run files are relative to the file's folder)."""
    data = tomllib.loads((EXAMPLES / example / name).read_text())
    cfg = data["task"]["config"]
    cfg["model"] = str(EXAMPLES / example / cfg["model"])
    return data


def task_config(example: str) -> dict[str, Any]:
    """The example's ``[task.config]`` (model path absolute)."""
    return run_file(example)["task"]["config"]


def sampler_rules(example: str) -> list[dict[str, Any]]:
    """The example's ``[sampler]`` rules."""
    return run_file(example)["sampler"]["config"]["rules"]
