"""Small tabular outputs: TSV logs (DVC plots read them) and Markdown tables."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def write_tsv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rows with the same keys, one line each, header first."""
    keys = list(rows[0]) if rows else []
    lines = ["\t".join(keys)] + ["\t".join(_cell(row[k]) for k in keys) for row in rows]
    path.write_text("\n".join(lines) + "\n")


def _cell(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"
