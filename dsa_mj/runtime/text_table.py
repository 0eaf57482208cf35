"""Aligned plain-text tables for the terminal (the reports' summaries): one formatter for them all."""

from __future__ import annotations


def plain_table(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> list[str]:
    """Aligned text columns; a cell holding "<br>" continues on the lines below, in its column."""
    split = [[c.split("<br>") for c in r] for r in [header, *rows]]
    widths = [max(len(part) for r in split for part in r[i]) for i in range(len(header))]
    lines = []
    for k, r in enumerate(split):
        for j in range(max(len(c) for c in r)):
            parts = [c[j] if j < len(c) else "" for c in r]
            lines.append("  ".join(p.ljust(w) for p, w in zip(parts, widths, strict=True)).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return lines
