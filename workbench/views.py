"""Pure HTML views of a session (no viser): the team summary and its records-over-time plot.

Everything shown is escaped; numbers come from :class:`~workbench.sessions.Session` only.
"""

from __future__ import annotations

import html
import statistics
import struct
import zlib
from collections.abc import Sequence

import numpy as np

from workbench.sessions import Record, Session

__all__ = ["png_bytes", "records_plot_svg", "summary_html"]

_PALETTE = ("#2855e6", "#d93025", "#1e8e3e", "#b06000", "#7b1fa2", "#00838f", "#5d4037", "#c2185b")


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def summary_html(session: Session) -> str:
    """Per annotator and for the team: goldens, negatives, retractions, reviews, time per item.

    Args:
        session: The session.
    """
    log = session.log
    active = session.records
    names = sorted({r.annotator for r in log if r.kind in ("golden", "negative", "retraction")})
    rows = []
    for who in [*names, None]:
        mine = [r for r in active if who is None or r.annotator == who]
        reviews = [session.review_of(r.record_id) for r in mine]
        accepted = sum(v is not None and v.decision == "accept" for v in reviews)
        rejected = sum(v is not None and v.decision == "reject" for v in reviews)
        retracted = sum(r.kind == "retraction" and (who is None or r.annotator == who) for r in log)
        secs = [r.seconds for r in mine if r.seconds > 0]
        median = f"{statistics.median(secs):.0f} s" if secs else "–"
        label = "<b>team</b>" if who is None else _e(who)
        rows.append(
            f"<tr><td>{label}</td><td>{sum(r.kind == 'golden' for r in mine)}</td>"
            f"<td>{sum(r.kind == 'negative' for r in mine)}</td><td>{retracted}</td>"
            f"<td>{accepted} / {rejected}</td><td>{median}</td></tr>"
        )
    head = (
        "<tr><th>annotator</th><th>golden</th><th>negative</th><th>retracted</th>"
        "<th>accepted / rejected</th><th>median time</th></tr>"
    )
    table = f'<table id="team-summary" style="font-size:0.8em;width:100%">{head}{"".join(rows)}</table>'
    return table + records_plot_svg([r for r in log if r.kind in ("golden", "negative")])


def records_plot_svg(records: Sequence[Record], width: int = 300, height: int = 120) -> str:
    """Cumulative saved records over time, one line per annotator (an inline SVG).

    Args:
        records: Golden and negative records (retracted ones included: it is work done).
        width: Plot width in pixels.
        height: Plot height in pixels.
    """
    if not records:
        return "<div style='font-size:0.8em;color:#888'>no records yet</div>"
    t0 = min(r.saved_at for r in records)
    t1 = max(r.saved_at for r in records)
    span = max(t1 - t0, 1.0)
    by: dict[str, list[float]] = {}
    for r in sorted(records, key=lambda r: r.saved_at):
        by.setdefault(r.annotator, []).append(r.saved_at)
    top = max(len(v) for v in by.values())
    pad = 22
    lines = []
    legend = []
    for i, (who, times) in enumerate(sorted(by.items())):
        color = _PALETTE[i % len(_PALETTE)]
        pts: list[tuple[float, float]] = [(pad, height - pad)]
        for k, t in enumerate(times, start=1):
            x = pad + (t - t0) / span * (width - 2 * pad)
            y = height - pad - k / top * (height - 2 * pad)
            pts.append((x, pts[-1][1]))
            pts.append((x, y))
        path = " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)
        lines.append(f'<polyline fill="none" stroke="{color}" stroke-width="1.5" points="{path}"/>')
        legend.append(f'<span style="color:{color}">■</span> {_e(who)} ({len(times)})')
    minutes = span / 60
    axis = (
        f'<line x1="{pad}" y1="{height - pad}" x2="{width - pad}" y2="{height - pad}" stroke="#999"/>'
        f'<line x1="{pad}" y1="{pad}" x2="{pad}" y2="{height - pad}" stroke="#999"/>'
        f'<text x="{pad}" y="{height - 6}" font-size="9">0</text>'
        f'<text x="{width - pad - 30}" y="{height - 6}" font-size="9">{minutes:.0f} min</text>'
        f'<text x="2" y="{pad + 3}" font-size="9">{top}</text>'
    )
    return (
        f'<svg id="records-plot" width="{width}" height="{height}" viewBox="0 0 {width} {height}">'
        f"{axis}{''.join(lines)}</svg><div style='font-size:0.8em'>{' · '.join(legend)}</div>"
    )


def png_bytes(image: np.ndarray) -> bytes:
    """Encode an ``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA uint8 image as PNG (no imaging library).

    Args:
        image: The pixels, top row first.
    """
    img = np.ascontiguousarray(image, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W, 3|4) image, got shape {img.shape}")
    h, w, c = img.shape
    raw = np.concatenate([np.zeros((h, 1), dtype=np.uint8), img.reshape(h, w * c)], axis=1).tobytes()

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", w, h, 8, 6 if c == 4 else 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )
