"""The Markdown report of a reproduction: per experiment, each quantity's paper value, theory, this run, and the verdict."""

from __future__ import annotations

import datetime
from pathlib import Path

from hexapole_bringup.experiment import Result


def verdict(ok: bool | None) -> str:
    return {True: "yes", False: "**NO**", None: "-"}[ok]


def write_report(path: Path, results: dict[str, tuple[str, Result]], header: list[str]) -> str:
    lines = ["# Reproduction of Zhang, Long and Menq (2013), Sec. IV", "",
             f"Written {datetime.datetime.now():%Y-%m-%d %H:%M} by scripts/reproduce-paper.", "", *header, ""]
    total = sum(1 for _, r in results.values() for row in r.rows if row.ok is not None)
    passed = sum(1 for _, r in results.values() for row in r.rows if row.ok)
    lines += [f"**{passed} of {total} judged quantities match.**", ""]
    for title, result in results.values():
        lines += section_lines(title, result)
    text = "\n".join(lines)
    path.write_text(text)
    return text


def section_lines(title: str, result: Result) -> list[str]:
    """One experiment's section: its table of quantities, figures and details."""
    lines = [f"## {title}", "", "| quantity | paper | theory | this run | tolerance | match |", "| --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {r.quantity} | {r.paper} | {r.theory} | {r.measured} | {r.tolerance} | {verdict(r.ok)} |" for r in result.rows]
    lines.append("")
    lines += [f"![{f.stem}]({f.name})" for f in result.figures]
    if result.notes:
        lines += ["", "<details><summary>details</summary>", "", *[f"- {n}" for n in result.notes], "", "</details>"]
    lines.append("")
    return lines
