"""Fig. 3: the 1-D cost landscape under shifted domains and risk aggregation."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from riskdr_core import ConfigError, PluginNotFoundError
from riskdr_core.cli.main import app
from riskdr_core.tools.landscape import DoubleWell, basin_width, landscape


@pytest.fixture(scope="module")
def land():
    return landscape(risks=["mean", "max", "min"], deltas=[0.0, 0.1, 0.3, 0.5], domains=16,
                     seed=0, num_u=801)


def test_shapes_and_shifts(land):
    D, R, N = 4, 16, 801
    assert land.u.shape == land.base.shape == (N,)
    assert land.eps.shape == (D, R) and land.shifted.shape == (D, N, R)
    for d, delta in enumerate(land.deltas):
        assert np.all(np.abs(land.eps[d]) <= delta + 1e-12)
    # the same draws scaled by δ
    np.testing.assert_allclose(land.eps[3] / 0.5, land.eps[1] / 0.1)
    # J^(r)(u) = J(u + ε_r)
    J = DoubleWell()
    np.testing.assert_allclose(land.shifted[2, :, 5], J(land.u + land.eps[2, 5]))
    assert set(land.aggregates) == {"mean", "max", "min"}


def test_aggregates_use_risk_plugins(land):
    sh = land.shifted
    np.testing.assert_allclose(land.aggregates["mean"], sh.mean(-1), atol=1e-5)
    np.testing.assert_allclose(land.aggregates["max"], sh.max(-1), atol=1e-5)
    np.testing.assert_allclose(land.aggregates["min"], sh.min(-1), atol=1e-5)
    # δ = 0: every domain is the nominal cost
    for agg in land.aggregates.values():
        np.testing.assert_allclose(agg[0], land.base, atol=1e-5)
    # cvar with α = 1 is the mean; options parse as name:key=value
    cv = landscape(risks=["cvar:alpha=1.0", {"name": "cvar", "config": {"alpha": 0.01}}],
                   deltas=[0.3], domains=8, num_u=101)
    np.testing.assert_allclose(cv.aggregates["cvar:alpha=1.0"][0], cv.shifted[0].mean(-1),
                               atol=1e-5)
    np.testing.assert_allclose(cv.aggregates["cvar:alpha=0.01"][0], cv.shifted[0].max(-1),
                               atol=1e-5)


def test_basin_shaping(land):
    """Optimism widens the narrow well's basin, pessimism narrows it; more so as δ grows."""
    w = land.basin_width
    nominal = land.base_basin_width
    assert nominal > 0
    for name in w:
        assert w[name][0] == pytest.approx(nominal)
    for d in range(1, 4):
        assert w["min"][d] > nominal > w["max"][d]
    assert np.all(np.diff(w["min"]) > 0) and np.all(np.diff(w["max"]) <= 0)
    assert w["max"][-1] == 0.0  # δ beyond the well's half-width: the well vanishes


def test_basin_width_helper():
    u = np.linspace(-1, 1, 201)
    v = np.where(np.abs(u) < 0.2, 0.0, 1.0)
    assert basin_width(u, v, 0.0, 0.5, 0.1) == pytest.approx(0.4, abs=0.02)
    assert basin_width(u, v, 0.8, 0.5, 0.1) == 0.0
    assert basin_width(u, np.ones_like(u), 0.0, 0.5, 1.0) == 0.0


def test_reproducible_and_errors():
    a = landscape(deltas=[0.2], domains=4, num_u=51, seed=3)
    b = landscape(deltas=[0.2], domains=4, num_u=51, seed=3)
    np.testing.assert_array_equal(a.eps, b.eps)
    assert not np.array_equal(a.eps, landscape(deltas=[0.2], domains=4, num_u=51,
                                               seed=4).eps)
    with pytest.raises(ConfigError, match="deltas"):
        landscape(deltas=[-0.1])
    with pytest.raises(ConfigError, match="deltas"):
        landscape(deltas=[])
    with pytest.raises(ConfigError, match="domains"):
        landscape(domains=0)
    with pytest.raises(PluginNotFoundError, match="nosuch"):
        landscape(risks=["nosuch"])
    with pytest.raises(ConfigError, match="alpha"):
        landscape(risks=["cvar:alpha=3"])


def test_cli_writes_files(tmp_path):
    out = tmp_path / "land"
    r = CliRunner().invoke(app, ["landscape", "--risk", "mean", "--risk",
                                 "cvar:alpha=0.25,tail=lower", "--deltas", "0.1,0.4",
                                 "--domains", "8", "--num-u", "201", "--out", str(out)])
    assert r.exit_code == 0, r.output
    for name in ("landscape.png", "landscape.pdf", "landscape.csv", "landscape.npz",
                 "landscape.json"):
        assert (out / name).is_file(), name
    rows = list(csv.reader((out / "landscape.csv").open()))
    assert rows[0] == ["delta", "u", "J", "mean", "cvar:alpha=0.25,tail=lower"]
    assert len(rows) == 1 + 2 * 201
    meta = json.loads((out / "landscape.json").read_text())
    assert meta["deltas"] == [0.1, 0.4] and meta["domains"] == 8
    with np.load(out / "landscape.npz") as z:
        assert z["shifted"].shape == (2, 201, 8)
    r = CliRunner().invoke(app, ["landscape", "--deltas", "a,b", "--out", str(out)])
    assert isinstance(r.exception, ConfigError)
