"""``itire paper``: the reproduction benchmark's contract (summary.json, figures) and its figures
against the issue's bounds (the paper's max mean-trend errors)."""

from __future__ import annotations

import json

import pytest

from itire.analysis.paper import PAPER_FIGURES
from itire.cli import main


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--out", str(out)]) == 0
    data = json.loads((out / "summary.json").read_text())
    return out, data


def test_summary_shape_and_figures(summary):
    out, data = summary
    assert set(data) == {"paper-test-1", "paper-test-2"}
    for test in data.values():
        assert set(test) == {"sbfe", "sbfe-paper", "frtm-fit"}
        for figures in test.values():
            assert set(figures) == {"fz_pct", "fx_pct", "speed_pct"}
    pngs = sorted(p.name for p in out.glob("*.png"))
    for test in data:
        for method in data[test]:
            for kind in ("loads", "regenerated", "speed"):
                assert f"{test}_{method}_{kind}.png" in pngs


@pytest.mark.parametrize("test", ["paper-test-1", "paper-test-2"])
@pytest.mark.parametrize("method", ["sbfe", "frtm-fit"])
def test_at_or_below_the_papers_errors(summary, test, method):
    """sbfe (paper model, angle reference) and frtm-fit (bending model) meet the paper's figures."""
    figures = summary[1][test][method]
    assert figures["fz_pct"] <= PAPER_FIGURES[test]["fz_pct"]
    assert figures["fx_pct"] <= PAPER_FIGURES[test]["fx_pct"]
    assert figures["speed_pct"] <= 0.5


def test_literal_recipe_rotates_the_force_vector(summary):
    """sbfe-paper (theta = 0 at the strain peak) loses most of Fx on the printed model (docs/physics.md 1)."""
    for test in ("paper-test-1", "paper-test-2"):
        assert summary[1][test]["sbfe-paper"]["fx_pct"] > 50.0


def test_out_must_be_a_directory(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["paper", "--out", str(f)]) == 2
    assert "is not a directory" in capsys.readouterr().err
