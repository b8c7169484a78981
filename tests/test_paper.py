"""``detube figures`` writes the paper's figures; the model is held to the statements it reproduces."""
import csv
import json
import os
import subprocess
import sys

import pytest


@pytest.fixture(scope="module")
def figdir(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    p = subprocess.run([sys.executable, "-m", "detube", "figures", str(out)], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    return out


def claim(figdir, text):
    return next(c for c in json.load(open(figdir / "claims.json")) if c["claim"].startswith(text))


def test_every_figure_is_written_as_png_and_csv(figdir):
    for n in range(2, 8):
        png, csvf = figdir / f"fig{n}.png", figdir / f"fig{n}.csv"
        assert png.stat().st_size > 10_000
        with open(png, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
        rows = list(csv.reader(open(csvf)))
        assert len(rows) > 20 and all(len(r) == len(rows[0]) for r in rows)


def test_fig5_curves_start_at_zero_and_end_at_loss_of_tension(figdir):
    rows = list(csv.DictReader(open(figdir / "fig5.csv")))
    strains = [float(r["L/B=6_strain"]) for r in rows if r["L/B=6_strain"]]
    assert strains[0] == 0.0 and max(strains) == pytest.approx(0.1575, abs=5e-4)


def test_reproduced_statements(figdir):
    c = claim(figdir, "max actuation strain at loss of tension, L/B = 6")
    assert c["holds"] and abs(float(c["model"].rstrip("%")) - 15.0) < 1.0
    assert claim(figdir, "field at ring over field at middle, L/B = 6")["holds"]
    assert claim(figdir, "actuation falls as L/B grows")["holds"]
    assert claim(figdir, "loss of tension precedes breakdown")["holds"]
    assert claim(figdir, "field at ring and middle differ by under 10%")["holds"]


def test_statements_not_reproduced_are_reported_with_the_models_number(figdir):
    c = claim(figdir, "max actuation strain at loss of tension, L/B = 0.5")
    assert not c["holds"] and c["model"] == "238.1%" and c["paper"] == "about 316%"
    assert "clamped" in c["note"]
    md = open(figdir / "claims.md").read()
    assert "| max actuation strain at loss of tension, L/B = 0.5 | about 316% | 238.1% | no |" in md
