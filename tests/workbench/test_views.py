"""Pure views: the team summary, the records plot and the PNG encoder."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from workbench.catalog import demo_catalog
from workbench.controller import AnnotationController
from workbench.sessions import Session
from workbench.views import png_bytes, records_plot_svg, summary_html


def test_png_bytes_decode_to_the_same_pixels() -> None:
    image = pytest.importorskip("PIL.Image")
    rng = np.random.default_rng(0)
    for channels in (3, 4):
        pixels = rng.integers(0, 256, size=(7, 5, channels), dtype=np.uint8)
        back = np.asarray(image.open(io.BytesIO(png_bytes(pixels))))
        assert back.shape == pixels.shape and np.array_equal(back, pixels)
    with pytest.raises(ValueError, match="expected an"):
        png_bytes(np.zeros((2, 2), dtype=np.uint8))


def test_summary_counts_per_annotator_and_team(tmp_path: Path) -> None:
    catalog = demo_catalog()
    session = Session(tmp_path, "s")
    now = [1000.0]
    for who, n, spent in (("ann", 3, 30.0), ("bob", 1, 12.0)):
        ctl = AnnotationController(catalog, session, who, clock=lambda: now[0])
        for env_id in catalog.ids()[:n]:
            ctl.open(env_id)
            ctl.suggest()
            now[0] += spent
            ctl.submit()
    ann = [r for r in session.records if r.annotator == "ann"]
    session.retract(ann[0].record_id, "ann", "oops")
    session.review(ann[1].record_id, "bob", "reject", "wrong")
    html = summary_html(session)
    rows = {cells[0]: cells[1:] for cells in _rows(html)}
    assert rows["ann"] == ["2", "0", "1", "0 / 1", "30 s"]
    assert rows["bob"] == ["1", "0", "0", "0 / 0", "12 s"]
    assert rows["<b>team</b>"] == ["3", "0", "1", "0 / 1", "30 s"]
    svg = records_plot_svg(session.log[:0])
    assert "no records yet" in svg
    plot = records_plot_svg([r for r in session.log if r.kind == "golden"])
    assert plot.count("<polyline") == 2 and "ann (3)" in plot and "bob (1)" in plot


def _rows(html: str) -> list[list[str]]:
    import re

    out = []
    for tr in re.findall(r"<tr>(.*?)</tr>", html):
        cells = re.findall(r"<td>(.*?)</td>", tr)
        if cells:
            out.append(cells)
    return out
