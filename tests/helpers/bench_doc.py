"""Writing a benchmark's Markdown page (docs/bench/*.md)."""

from __future__ import annotations

from pathlib import Path


def write_bench_doc(path: Path, lines: list[str]) -> None:
    """Write ``lines`` as the page at ``path`` (creating its folder) and print them."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    print("\n".join(lines))
