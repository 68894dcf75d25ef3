"""Bad input, every command: exit status 2, one line naming the field / file / plugin, no
traceback, nothing previously written lost.

Everything runs in-process (typer's CliRunner) and is refused during validation, before any
physics is compiled. ``riskdr_core.cli.main.main`` prints a :class:`RiskdrError` as
``error: <message>`` and exits 2; :func:`bad` does the same with what CliRunner catches.
"""

from __future__ import annotations

import os

import pytest
from typer.testing import CliRunner

from riskdr_core.cli.main import app
from riskdr_core.errors import RiskdrError

SENTINEL = "keep.txt"


def bad(args: list[str]) -> str:
    """Invoke ``riskdr ARGS``; assert exit 2, one stderr line, no traceback; return it."""
    res = CliRunner().invoke(app, args, catch_exceptions=True)
    if isinstance(res.exception, RiskdrError):
        code, err = 2, f"error: {res.exception}\n"
    elif res.exception is None or isinstance(res.exception, SystemExit):
        code, err = res.exit_code, res.stderr
    else:
        raise res.exception
    assert code == 2, (code, res.output)
    assert "Traceback" not in err and "Traceback" not in res.output
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def out(tmp_path):
    """An output dir holding an earlier result that bad input must not touch."""
    d = tmp_path / "out"
    d.mkdir()
    (d / SENTINEL).write_text("earlier result")
    yield d
    assert sorted(os.listdir(d)) == [SENTINEL]
    assert (d / SENTINEL).read_text() == "earlier result"


# ----------------------------------------------------------------------- riskdr run
RUN = [
    (["--samples", "0"], "planner.samples=0"),
    (["--domains", "-1"], "episode.domains=-1"),
    (["--risk", "cvar", "--alpha", "0"], "alpha=0.0"),
    (["--alpha", "0.2"], "risk operator 'mean' has no alpha option; operators that take it:"),
    (["--risk", "cvar", "--alpha", "1.5"], "alpha=1.5"),
    (["--risk", "var", "--tail", "middle"], "tail='middle'"),
    (["--sigma", "-0.1"], "sigma=-0.1"),
    (["--algorithm", "mppi", "--set", "algorithm.config.temperature=-1"], "temperature=-1"),
    (["--set", "planner.horizon=0.001"], "shorter than one planner step"),
    (["--set", "planner.knots=0"], "planner.knots=0"),
    (["--set", "planner.knots=1", "--set", "planner.interpolation=linear"], "at least 2 knots"),
    (["--seed", "0"], "seed=0"),
    (["--set", "episode.seconds=nan"], "finite"),
    (["--set", "episode.secnds=2"], "episode.secnds: unknown key"),
    (["--set", "planner.sample=64"], "did you mean 'samples'? allowed: samples, horizon"),
    (["--risk", "cvar:alfa=0.2"], "did you mean 'alpha'? allowed: alpha, tail"),
    # a plugin's own size checks run before any output (its init / ask traced for shapes)
    (["--algorithm", "open_es", "--samples", "33"], "needs an even number of samples"),
    (["--set", "planner.samples=many"], "planner.samples='many'"),
    (["--risk", "maxx"], "did you mean 'max'"),
    (["--task", "pushtt"], "did you mean 'pusht'"),
    (["--algorithm", "ppi"], "no riskdr.spc plugin named 'ppi'"),
    (["--backend", "warpp"], "no riskdr.backends plugin named 'warpp'"),
    (["--set", "risk.config.alhpa=0.1", "--risk", "cvar"], "alhpa: unknown key"),
    (["--set", "episode.replan_period=0.0015"], "multiple of exec_dt"),
    # seeds: PRNGKey takes a uint32
    (["--seed", "4294967296"], "seed=4294967296"),
    (["--seed", "99999999999999999999"], "less than or equal to 4294967295"),
    (["--set", "seed=1.5"], "seed=1.5"),
    # booleans and strings are not numbers
    (["--set", "planner.samples=true"], "planner.samples=True"),
    (["--set", "planner.horizon=false"], "planner.horizon=False"),
    (["--set", "episode.domains=2.5"], "episode.domains=2.5"),
    (["--set", "episode.seconds='2'"], "episode.seconds='2'"),
    (["--seconds", "0.01"], "shorter than one replan"),
    # one plugin syntax everywhere
    (["--risk", "cvar:alpha=1.5"], "alpha=1.5"),
    (["--risk", "cvar:alpha"], "must look like key=value"),
    (["--risk", ":alpha=0.2"], "no plugin name"),
    (["--risk", "entropic:gamma=nan"], "gamma"),
    (["--algorithm", "mppi", "--set", "algorithm.config={temperature = -1}"],
     "temperature=-1"),
    (["--set", "risk=cvar:alpha=1.5"], "alpha=1.5"),
    (["--set", "risk=:alpha=0.2"], "--set risk: ':alpha=0.2' has no plugin name"),
    (["--set", "risk=3"], "risk=3"),
    (["--set", "sampler.config.rules=[]"], "needs sampler.name beside sampler.config"),
    (["--set", "planner.interpolation=quadratic"], "planner.interpolation='quadratic'"),
    (["--set", "planner.risk_mode=avg"], "planner.risk_mode='avg'"),
    (["--set", "planner.iterations=0"], "planner.iterations=0"),
    (["--set", "episode.exec_dt=0"], "episode.exec_dt=0"),
    (["--backend", "mujoco", "--set", "backend.config.nthread=-1"], "nthread=-1"),
    (["--set", "planner.samples"], "must look like key.path=value"),
    (["--set", "=3"], "empty key"),
    (["--set", "planner=3"], "planner=3"),
    (["--set", "planner={samples = 3, samples = 4}"], "--set planner: duplicate key 'samples'"),
    (["--risk", "cvar", "--set", "risk.config={alpha: 0.1, alpha: 0.2}"],
     "--set risk.config: duplicate key 'alpha'"),
    # memory, wall time, threads
    (["--domains", "4096", "--samples", "4096"], "--force-memory"),
    (["--seconds", "10000000"], "more than the bound of 24 h"),
    (["--backend", "mujoco:nthread=100000"], "nthread: must be at most"),
]


@pytest.mark.parametrize(("args", "expected"), RUN, ids=[" ".join(a) for a, _ in RUN])
def test_run(args, expected, out):
    line = bad(["run", "--no-video", *args, "--out", str(out)]
               if "--seconds" in args else
               ["run", "--no-video", "--seconds", "0.1", *args, "--out", str(out)])
    assert expected in line, line


# ------------------------------------------------------------------- config files
FILES = [
    ("bad.toml", "[planner\nsamples = 3\n", "is malformed"),
    ("bad.yaml", "planner: [1, 2\n", "is malformed"),
    ("bad.json", '{"planner": ', "is malformed"),
    ("list.yaml", "- 1\n- 2\n", "mapping at top level"),
    ("conf.ini", "[a]\n", "unknown format"),
    ("typo.toml", "[planer]\nsamples = 3\n", "planer: unknown key"),
    ("type.toml", "[episode]\ndomains = 'four'\n", "episode.domains='four'"),
    ("bool.toml", "[planner]\nsamples = true\n", "planner.samples=True"),
    ("seed.yaml", "seed: 4294967297\n", "seed=4294967297"),
    ("short.toml", "[episode]\nseconds = 0.005\n", "shorter than one replan"),
    ("date.yaml", "seed: 2024-01-01\n", "not a number, string"),
    ("bom.toml", "\ufeff[planer]\nsamples = 3\n", "planer: unknown key"),  # BOM ignored
    # a key given twice: refused in every format (TOML's own rule)
    ("dup.yaml", "seed: 1\nseed: 2\n", "duplicate key 'seed' (line 2)"),
    ("dup_nested.yaml", "planner:\n  samples: 3\n  samples: 4\n",
     "duplicate key 'samples' (line 3)"),
    ("dup_flow.yaml", "planner: {samples: 3, samples: 4}\n", "duplicate key 'samples'"),
    ("dup.json", '{"seed": 1, "seed": 2}', "duplicate key 'seed'"),
    ("dup_nested.json", '{"planner": {"samples": 3, "samples": 4}}', "duplicate key 'samples'"),
    ("dup.toml", "seed = 1\nseed = 2\n", "is malformed"),
]


@pytest.mark.parametrize(("name", "text", "expected"), FILES, ids=[f[0] for f in FILES])
def test_config_file(name, text, expected, tmp_path, out):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    line = bad(["run", str(path), "--out", str(out)])
    assert expected in line, line
    if "config file" in line:  # a file-level problem names the file
        assert name in line, line


@pytest.mark.parametrize("suffix", [".toml", ".yaml"])
def test_non_utf8_config(suffix, tmp_path, out):
    path = tmp_path / f"latin1{suffix}"
    path.write_bytes("seed = 1 # caf\u00e9\n".encode("latin-1"))
    line = bad(["run", str(path), "--out", str(out)])
    assert "is not UTF-8" in line and path.name in line


@pytest.mark.parametrize(("levels", "width"), [(11, 9), (30, 9)])
def test_yaml_alias_bomb(levels, width, tmp_path, out):
    """9**11 values from 99 aliases (expansion bound), or 270 aliases (alias bound)."""
    rows = ["a0: &a0 [" + ", ".join(['"x"'] * width) + "]"]
    rows += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]"
             for i in range(1, levels + 1)]
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(rows) + "\n")
    line = bad(["run", str(path), "--out", str(out)])
    assert "alias bomb" in line and "bomb.yaml" in line


def test_oversized_config(tmp_path, out):
    path = tmp_path / "huge.toml"
    path.write_text("# " + "x" * (2 << 20) + "\n")
    line = bad(["run", str(path), "--out", str(out)])
    assert "limited to" in line and "huge.toml" in line


def test_missing_config_file(tmp_path, out):
    assert "does not exist" in bad(["run", str(tmp_path / "nope.toml"), "--out", str(out)])


def test_directory_as_config_file(tmp_path, out):
    assert "not a file" in bad(["run", str(tmp_path), "--out", str(out)])


# ------------------------------------------------------------------------- riskdr study
QUICK_RISK_AXIS = 'study.grid.risk=["cvar:alpha=0.5"]'
STUDY = [
    (["--set", 'study.grid.risk=["cvar:alpha=1.5"]'], "axes 'risk.name' and 'risk' overlap"),
    (["--set", "study.seeds=[4294967297]"], "seeds must be >= 1 and <= 4294967295"),
    (["--set", "study.seeds=99999999999999999999"], "study.seeds=99999999999999999999"),
    (["--set", "study.seeds=0"], "study.seeds=0"),
    (["--set", "study.seeds=[]"], "at least one seed"),
    (["--set", "study.seeds=[1, 1]"], "duplicate seeds"),
    (["--set", "study.seeds=true"],
     "study.seeds=True: Input should be a valid integer or a valid list"),
    (["--set", "study.grid.seed=[1, 2]"], "'seed' cannot be a grid axis"),
    (["--set", "study.grid.episode.domainz=[1]"], "did you mean 'episode.domains'"),
    (["--set", "study.grid.planner.knots=[]"], "empty list"),
    (["--set", "study.grid.planner.knots=[3, 3]"], "duplicate values"),
    (["--set", "episode.domains=4"], "grid axis 'episode.domains'"),
    (["--set", "risk.name=max"], "grid axis 'risk.name'"),
    (["--set", "study.grid.planner.samples=[100000]"], "--force-memory"),
    (["--set", "episode.seconds=100000"], "pass --force-size to run it anyway"),
    (["--set", "study.figure_domains=[7]"], "study.figure_domains"),
    (["--set", "study.seed_batch=0"], "study.seed_batch=0"),
    (["--set", "study.seedz=3"], "did you mean 'seeds'?"),
    (["--set", 'study.grid.algorithm.name=["open_es"]', "--set", "planner.samples=33"],
     "needs an even number of samples"),
]


@pytest.mark.parametrize(("args", "expected"), STUDY, ids=[" ".join(a) for a, _ in STUDY])
def test_study_preset(args, expected, out):
    line = bad(["study", "--preset", "quick", "--no-progress", *args, "--out", str(out)])
    assert expected in line, line


def _risk_axis_study(tmp_path, values: str) -> str:
    path = tmp_path / "risk_axis.toml"
    path.write_text(f'[episode]\nseconds = 0.1\n[study]\nseeds = 1\n[study.grid]\n'
                    f'risk = {values}\n')
    return str(path)


def test_study_set_of_a_plugin_axis_option(tmp_path, out):
    study = _risk_axis_study(tmp_path, '["mean", "entropic"]')
    line = bad(["study", study, "--set", "risk.config.beta=2", "--out", str(out)])
    assert "grid axis 'risk' sets 'risk.config.beta'" in line


def test_study_grid_value_validated_against_plugin(tmp_path, out):
    study = _risk_axis_study(tmp_path, '["mean", "cvar:alpha=1.5"]')
    line = bad(["study", study, "--out", str(out)])
    assert "alpha=1.5" in line and "less than or equal to 1" in line and "grid cell" in line


def test_study_inline_table_grid_value(tmp_path, out):
    study = _risk_axis_study(tmp_path, '[{name = "entropic", config = {gama = 1.0}}]')
    assert "gama: unknown key" in bad(["study", study, "--out", str(out)])


def test_study_unknown_preset(out):
    assert "did you mean 'quick'" in bad(["study", "--preset", "quik", "--out", str(out)])


def test_study_needs_file_or_preset(out):
    assert "--preset NAME" in bad(["study", "--out", str(out)])


# ------------------------------------------------------------------ bench, landscape
@pytest.mark.parametrize(("args", "expected"), [
    (["--backend", "nosuch"], "no riskdr.backends plugin named 'nosuch'"),
    (["--backend", "mujoco", "--option", "mujoco.chunk_size=0"], "chunk_size=0"),
    (["--backend", "mujoco", "--option", "mujoco.chunksize=2"], "did you mean 'chunk_size'"),
    (["--backend", "mujoco", "--option", "warp.graph=false"], "not measured here"),
    (["--backend", "warp", "--option", "warp.fused_tail=maybe"],  # a union: one message
     "fused_tail='maybe': Input should be a valid boolean or 'auto'"),
])
def test_bench_backends_and_options_checked_before_measuring(args, expected):
    """Also without --in-process: nothing is measured (no process started per R)."""
    assert expected in bad(["bench", *args])


@pytest.mark.parametrize("args", [["bench", "-K", "0"], ["study", "--cpu-devices", "0"],
                                  ["run", "--bogus"], ["nosuchcommand"]])
def test_option_parsing_errors_are_one_line_through_main(cli_main, args):
    """Typer's own checks (ranges, unknown options or commands) print one line, exit 2."""
    code, _, err = cli_main(args)
    assert code == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("error: "), err
    assert "--help" in err


def test_bench_memory_estimate():
    line = bad(["bench", "--in-process", "--backend", "mujoco", "-R", "4096", "-K", "4096"])
    assert "bench mujoco K=4096 R=4096 needs about" in line and "--force-memory" in line


@pytest.mark.parametrize(("args", "expected"), [
    (["--risk", "cvar:alpha=2"], "alpha=2"),
    (["--deltas", "a,b"], "--deltas 'a,b'"),
    (["--risk", "maxx"], "did you mean 'max'"),
])
def test_landscape(args, expected, out):
    assert expected in bad(["landscape", *args, "--out", str(out)])


# ------------------------------------------------------------- the same syntax, accepted
def test_run_plugin_spec_and_inline_tables_are_accepted():
    from riskdr_core.cli.run import plugin_flags
    from riskdr_core.experiment.runner import load_config

    cfg = load_config(None, ["algorithm.config={temperature=0.5}", "algorithm.name=mppi"],
                      plugin_flags("risk", "cvar:alpha=0.2,tail=lower"))
    assert cfg.risk.name == "cvar" and cfg.risk.config == {"alpha": 0.2, "tail": "lower"}
    assert cfg.algorithm.config == {"temperature": 0.5}


def test_set_of_a_plugin_field_takes_the_plugin_syntax():
    from riskdr_core.experiment.runner import load_config

    cfg = load_config(None, ["risk.config.beta=2", "risk=cvar:alpha=0.2,tail=lower",
                             "backend=mujoco", "sampler=uniform"], {})
    # the string replaces the whole plugin table: the plugin's defaults for the rest
    assert cfg.risk.name == "cvar" and cfg.risk.config == {"alpha": 0.2, "tail": "lower"}
    assert cfg.backend.name == "mujoco" and cfg.backend.config == {}
    assert cfg.sampler.name == "uniform"
    cfg = load_config(None, ["risk=cvar", "risk.config.alpha=0.3"], {})
    assert cfg.risk.name == "cvar" and cfg.risk.config == {"alpha": 0.3}


@pytest.mark.parametrize(("text", "value"), [
    ("1e12", 1e12), ("0.5", 0.5), ("3", 3), ("true", True), ("[mean, max]", ["mean", "max"]),
    ("{temperature=0.5}", {"temperature": 0.5}), ("{alpha: 0.2}", {"alpha": 0.2}),
    ('{name = "cvar", config = {alpha = 0.2}}', {"name": "cvar", "config": {"alpha": 0.2}}),
    ("cvar:alpha=0.2", "cvar:alpha=0.2"), ("2024-01-01", "2024-01-01"),
    ('{"risk": ["cvar:alpha=0.5,tail=upper", "max"], "episode.domains": [0, 4]}',
     {"risk": ["cvar:alpha=0.5,tail=upper", "max"], "episode.domains": [0, 4]}),
    ("{risk = 'cvar:alpha=0.5,tail=upper', n = 2}", {"risk": "cvar:alpha=0.5,tail=upper",
                                                     "n": 2})])
def test_parse_value(text, value):
    from riskdr_core.experiment.config import parse_value

    assert parse_value(text) == value


def test_auto_backend_is_printed_and_explicit_names_kept(monkeypatch):
    from riskdr_core.experiment import config
    monkeypatch.setattr(config, "_AUTO", None)
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    cfg = config.validate_run({})
    assert cfg.backend.name == "mujoco"
    assert cfg.backend_note() == "backend: mujoco (auto: CPU)"
    auto = config.validate_run({"backend": {"name": "auto"}})
    assert auto.backend.name == "mujoco" and auto.backend_note()
    explicit = config.validate_run({"backend": {"name": "mjx"}})
    assert explicit.backend.name == "mjx" and explicit.backend_note() is None
    monkeypatch.setattr(config, "_AUTO", None)


def test_study_set_of_a_table_above_a_grid_axis():
    """A table set above an axis is kept when it leaves the axis's field to the axis, and
    refused (one line) when it gives that field too."""
    from riskdr_core.errors import ConfigError
    from riskdr_core.experiment.study_file import load_study

    data = {"episode": {"seconds": 0.1},
            "mismatch": {"friction": {"field": "geom_friction", "cols": [0], "value": 1.0}},
            "study": {"seeds": 1, "grid": {"mismatch.friction.value": [0.5, 2.0]}}}
    table = "mismatch.friction={field = \"pair_friction\", cols = [0, 1], mode = \"scale\"}"
    study = load_study(data, [table])
    assert study.base.mismatch["friction"].field == "pair_friction"
    with pytest.raises(ConfigError, match=r"grid axis 'mismatch\.friction\.value' sets"):
        load_study(data, ["mismatch.friction={field = \"pair_friction\", value = 3.0}"])
    with pytest.raises(ConfigError, match=r"grid axis 'mismatch\.friction\.value' sets"):
        load_study(data, ["mismatch.friction.value=3.0"])
