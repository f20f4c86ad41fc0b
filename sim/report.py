"""The paper-vs-emmae comparison table (``emmae table``), regenerated, never typed."""
from __future__ import annotations

import re
from multiprocessing import get_context
from pathlib import Path

from .paper import PAPER_RESULTS, TABLE_SCENARIOS

BEGIN, END = "<!-- emmae table: begin -->", "<!-- emmae table: end -->"


def _run(name):
    from .runner import run_scenario

    _, r, m = run_scenario(name)
    return name, m


def _f(v):
    return "not isolated" if v is None else f"{v:.2f}"


def _r(v):
    return "not removed" if v is None else f"{v:.2f}"


def comparison_table(jobs: int = 2) -> str:
    """Run the paper scenarios (seed of each file) and format the markdown table."""
    if jobs > 1:
        with get_context("spawn").Pool(jobs) as pool:
            results = dict(pool.map(_run, TABLE_SCENARIOS))
    else:
        results = dict(map(_run, TABLE_SCENARIOS))
    lines = ["| scenario | fault | paper isolation [s] | emmae isolation [s] | paper removal [s] | emmae removal [s] | emmae declared [s] |",
             "|---|---|---|---|---|---|---|"]
    for name in TABLE_SCENARIOS:
        m, paper = results[name], PAPER_RESULTS[name]
        fig = paper["figure"]
        if not m.get("faults"):
            lines.append(f"| {name} ({fig}) | none | false alarms: {paper.get('false_alarms', '-')} | "
                         f"false-alarm time {m['false_alarm_time']:.2f} s, {m['declarations']} declarations | | | |")
            continue
        filtered = "isolation_filtered" in paper
        for f in m["faults"]:
            s = f["surface"]
            p_iso = (paper.get("isolation_filtered") if filtered else paper.get("isolation", {})).get(s, "-")
            iso = f["isolation_filtered"] if filtered else f["isolation"]
            p_rem = paper.get("removal", {}).get(s, "-")
            rem = f["removal_filtered"] if filtered else f["removal"]
            lines.append(f"| {name} ({fig}{', second stage' if filtered else ''}) | {s} {f['kind']} {f['start']:g}-{f['end']:g} s "
                         f"| {p_iso} | {_f(iso)} | {p_rem} | {_r(rem)} | {_f(f['declared'])} |")
        lines.append(f"| {name} | false-alarm time | | {m['false_alarm_time']:.2f} s | | | |")
    return "\n".join(lines)


def update_block(path, name: str, text: str) -> None:
    """Replace the block between ``<!-- emmae NAME: begin -->`` and ``<!-- emmae NAME: end -->``
    in a file (appended when the markers are missing)."""
    begin, end = f"<!-- emmae {name}: begin -->", f"<!-- emmae {name}: end -->"
    path = Path(path)
    doc = path.read_text()
    block = f"{begin}\n{text}\n{end}"
    if begin in doc and end in doc:
        doc = re.sub(re.escape(begin) + r".*?" + re.escape(end), lambda _: block, doc, flags=re.S)
    else:
        doc = doc.rstrip() + "\n\n" + block + "\n"
    path.write_text(doc)


def update_readme(path, table: str) -> None:
    """Replace the paper-vs-emmae table in a README."""
    update_block(path, "table", table)
