"""The fault campaign: each test injects one fault a car will meet and records one row of the
README's table -- fault, what the logger did, what was lost, time to recover.

Run it (CI does, in ``scripts/test-all``)::

    .venv/bin/python -m pytest tests/faults -q        # the table is printed at the end
    ITIRE_FAULT_TABLE=faults.md .venv/bin/python -m pytest tests/faults -q   # ... and written

A test records its row only after its assertions passed (the promise held), with figures it
measured (counts of rows, seconds), never with expected values typed in.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import pytest


@dataclass(frozen=True)
class CampaignRow:
    fault: str  # what was injected, e.g. "PostgreSQL restarted mid-drive"
    did: str  # what the logger did
    lost: str  # what was lost ("nothing" or what the fault itself destroyed), measured
    recover_s: float | None  # seconds from the fault to normal operation (None: not applicable)


_ROWS: list[CampaignRow] = []


class Campaign:
    """Handed to each fault test: ``campaign.row(fault, did, lost, recover_s)``."""

    def row(self, fault: str, did: str, lost: str, recover_s: float | None = None) -> None:
        _ROWS.append(CampaignRow(fault, did, lost, recover_s))


@pytest.fixture
def campaign() -> Campaign:
    return Campaign()


def markdown_table(rows: list[CampaignRow]) -> str:
    lines = ["| fault | what the logger did | what was lost | time to recover |", "|---|---|---|---|"]
    for r in rows:
        rec = "-" if r.recover_s is None else f"{r.recover_s:.2f} s"
        lines.append(f"| {r.fault} | {r.did} | {r.lost} | {rec} |")
    return "\n".join(lines) + "\n"


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not _ROWS:
        return
    table = markdown_table(_ROWS)
    terminalreporter.write_sep("=", "fault campaign")
    terminalreporter.write(table)
    path = os.environ.get("ITIRE_FAULT_TABLE")
    if path:
        with open(path, "w", encoding="utf-8") as f:
            f.write(table)
