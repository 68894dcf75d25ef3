"""``--help`` and ``riskdr list-plugins`` read well in an 80-column terminal.

Every command's help fits 80 columns with its descriptions wrapped beside a narrow column
of option names, flags show no value placeholder, nothing is cut with an ellipsis, and
``riskdr run`` shows the defaults its flags fall back to; the plugin table follows the
terminal's width.
"""

from __future__ import annotations

import re

import pytest
from typer.testing import CliRunner

from riskdr_core.cli.main import app

COMMANDS = ([], ["list-plugins"], ["run"], ["study"], ["plot"], ["landscape"], ["report"],
            ["view"], ["serve"], ["bench"], ["new-plugin"])


def invoke(args: list[str], columns: int = 80) -> str:
    res = CliRunner().invoke(app, args, env={"COLUMNS": str(columns)},
                             terminal_width=columns)
    assert res.exit_code == 0, res.output
    return res.output


def flat(text: str) -> str:
    """The text with every run of white space one space (wrapped lines joined)."""
    return " ".join(text.split())


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c) or "riskdr")
def test_help_is_readable_at_80_columns(cmd):
    text = invoke([*cmd, "--help"])
    lines = text.splitlines()
    assert max(map(len, lines)) <= 80, text
    assert "…" not in text and "<bool>" not in text, text  # nothing cut; flags take no value
    # an option's description starts within 34 columns: at least 46 for the text itself
    starts = [m.start(2) for ln in lines if (m := re.match(r"^  (-\S.*?)\s{2,}(\S.*)$", ln))]
    assert starts and max(starts) <= 34, text
    # wrapped description lines are indented to that column, never deeper
    assert all(len(ln) - len(ln.lstrip()) <= 34 for ln in lines if ln.strip()), text


def test_study_help_keeps_its_examples_whole():
    text = flat(invoke(["study", "--help"]))
    assert "--set 'study.grid.risk.name=[mean,max]'" in text  # no markup escape, not cut
    assert "a run config plus a [study] table" in text
    assert "Recompute every cell, even finished ones; replace another study found in OUT" \
        in text


def test_run_help_shows_the_defaults():
    from riskdr_core.cli.run import run_defaults
    from riskdr_core.episode.config import EpisodeConfig
    from riskdr_core.spc.config import PlannerConfig

    text = flat(invoke(["run", "--help"]))
    defaults = run_defaults()
    assert defaults["samples"] == PlannerConfig().samples  # the config model's own default
    assert defaults["domains"] == EpisodeConfig().domains
    for flag, field in (("--samples", "samples"), ("--domains", "domains"),
                        ("--seconds", "seconds"), ("--risk", "risk"), ("--seed", "seed"),
                        ("--task", "task"), ("--algorithm", "algorithm")):
        part = re.search(rf"{flag} <\w+> (.*?)(?= --[a-z])", text)
        assert part and f"[default: {defaults[field]}]" in part.group(1), (flag, text)
    assert "--set PATH=VALUE" in text and "--video / --no-video" in text


def test_command_list_is_not_cut():
    text = invoke(["--help"])
    commands = text[text.index("Commands:"):].splitlines()[1:]
    assert len([c for c in commands if c.strip()]) == len(COMMANDS) - 1
    assert not any(c.rstrip().endswith("...") for c in commands), text
    assert re.search(r"landscape +Fig\. 3: \S", text), text


def test_list_plugins_follows_the_terminal_width():
    narrow = invoke(["list-plugins"], 80)
    table = [ln for ln in narrow.splitlines() if ln[:1] in "┏┃┡│└"]
    assert table and max(map(len, table)) <= 80, narrow
    assert "predictive_sampling" in narrow  # names whole
    from riskdr_core import __version__

    assert f"riskdr {__version__}" in narrow  # distribution and version kept
    wide = invoke(["list-plugins"], 200)
    assert max(len(ln) for ln in wide.splitlines() if ln[:1] in "┏┃┡│└") <= 200
    assert re.search(r"group\s*┃\s*name\s*┃\s*distribution\s*┃\s*version\s*┃\s*extra", wide)
