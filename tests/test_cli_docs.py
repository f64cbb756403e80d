"""The flag tables of the docs list exactly the flags of each command's parser, with its defaults."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from eddy_cli.main import command_parsers

DOCS = Path(__file__).resolve().parents[1] / "docs"
TABLES = {"evaluate": ("evaluation.md", 0), "benchmark": ("evaluation.md", 1), "train": ("agents.md", 0), "sweep": ("scale.md", 0)}  # fmt: skip
"""Command -> (doc, which of its ``| flag | ...`` tables documents the command's flags)."""
FLAG = re.compile(r"--[a-z][a-z-]*")


def _table(doc: str, index: int) -> list[list[str]]:
    """The body rows (cells) of the ``index``-th table of ``doc`` whose first header cell is ``flag``."""
    tables: list[list[list[str]]] = []
    rows: list[list[str]] | None = None
    for line in (DOCS / doc).read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]] if line.startswith("|") else None
        if cells and cells[0] == "flag":
            rows = []
            tables.append(rows)
        elif cells is None:
            rows = None
        elif rows is not None and not set(cells[0]) <= {"-", " "}:
            rows.append(cells)
    return tables[index]


@pytest.fixture(scope="module")
def parsers() -> dict:
    return command_parsers()


@pytest.mark.parametrize("command", sorted(TABLES))
def test_each_flag_table_lists_exactly_the_parsers_flags(command: str, parsers: dict) -> None:
    doc, index = TABLES[command]
    rows = _table(doc, index)
    documented = [flag for row in rows for flag in FLAG.findall(row[0])]
    actions = {a.option_strings[-1]: a for a in parsers[command]._actions if a.option_strings}
    flags = sorted(set(actions) - {"--help"})
    assert sorted(documented) == flags, f"docs/{doc}: documented {sorted(documented)}, parser {flags}"
    if len(rows[0]) == 3:  # | flag | default | meaning |: a default the parser has is the one shown
        for row in rows:
            for flag in FLAG.findall(row[0]):
                default = actions[flag].default
                if default not in (None, False, []):
                    assert str(default) in row[1].replace("`", ""), f"docs/{doc}: {flag} defaults to {default}"
