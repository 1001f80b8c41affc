"""The bench tests' reports: a plot per expectation, one self-contained HTML file, a JSON summary.

- :func:`plot_checks` (in the worker, after each test): for every check with evidence,
  a PNG of its signals from a little before its window to a little after, the limits
  (a band, a line), the window shaded, the moment it was decided marked in its verdict's
  colour, and the test's events (what it drove, the faults' windows, pushes, reboots);
- :func:`write_html` (once, at the end of the session): the verdicts by requirement (the
  requirements no test covers among them, and the ids tests name that the requirements
  file does not have), then each test with its checks measured against their limits, its
  plots embedded as data URIs and a link to its trace.  One file, nothing fetched: it
  works offline and as a CI artefact;
- :func:`write_summary`: the same as JSON (``results.json``).
"""

from __future__ import annotations

import base64
import datetime
import html
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from host.analysis.signals import message_id, resolve, samples
from host.analysis.trace import Record
from host.analysis.verdict import Check
from host.base.jsonfile import write_json
from host.benchtest.record import Event, Evidence, Judged
from host.benchtest.requirements import Requirements

COLOURS = {
    "PASS": "#1a7f37",
    "FAIL": "#cf222e",
    "INCONCLUSIVE": "#bf8700",
    "ERROR": "#8250df",
    "SKIPPED": "#6e7781",
    "UNCOVERED": "#6e7781",
    "NOT RUN": "#6e7781",
}
ORDER = ("PASS", "SKIPPED", "NOT RUN", "INCONCLUSIVE", "FAIL", "ERROR")
"""The worst of a requirement's tests wins (a skipped test neither passes nor fails it)."""
EMPTY = {"NOT RUN": "its tests did not run (deselected)", "UNCOVERED": "no test covers it"}
MAX_PLOTS = 8
PAD_S = 0.15


@dataclass
class TestResult:
    """One test as the report shows it (from its report and its ``checks.json``)."""

    nodeid: str
    verdict: str
    requirements: tuple[str, ...] = ()
    duration_s: float = 0.0
    message: str = ""
    folder: str | None = None
    data: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, object]:
        return {
            "nodeid": self.nodeid,
            "verdict": self.verdict,
            "requirements": list(self.requirements),
            "duration_s": round(self.duration_s, 3),
            "message": self.message,
            "folder": self.folder,
            **{k: self.data.get(k) for k in ("bench", "firmware", "clock", "faults", "trace")},
            "checks": self.data.get("checks", []),
        }


def worst(verdicts: Sequence[str]) -> str:
    return max(verdicts, key=ORDER.index) if verdicts else "UNCOVERED"


def by_requirement(
    tests: Sequence[TestResult], reqs: Requirements, collected: Mapping[str, Sequence[str]]
) -> dict[str, tuple[str, list[TestResult]]]:
    """Each requirement (the file's, then ids only tests name) -> its verdict and its tests.

    The verdict is the worst of the tests that ran; NOT RUN when tests cover it but none
    ran (deselected); UNCOVERED when no test in the session names it.
    """
    ran: dict[str, list[TestResult]] = {}
    for t in tests:
        for rid in t.requirements:
            ran.setdefault(rid, []).append(t)
    named = {rid for ids in collected.values() for rid in ids} | set(ran)
    out: dict[str, tuple[str, list[TestResult]]] = {}
    for rid in [r.id for r in reqs.items] + sorted(named - set(reqs.by_id)):
        mine = ran.get(rid, [])
        verdict = (
            worst([t.verdict for t in mine])
            if mine
            else ("NOT RUN" if rid in named else "UNCOVERED")
        )
        out[rid] = (verdict, mine)
    return out


# -- plots -------------------------------------------------------------------------------
def _pyplot() -> Any:
    # deferred: matplotlib (~0.5 s to import) loads only when a report is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_checks(
    judged: Sequence[Judged], events: Sequence[Event], records: list[Record], out_dir: Path
) -> list[Path]:
    """One PNG per check with evidence (at most :data:`MAX_PLOTS`), ``plot-N.png``: the
    session's own checks and events (``plot-N`` is the N-th check of checks.json)."""
    paths: list[Path] = []
    end_all = records[-1].t_s if records else 0.0
    for i, one in enumerate(judged, start=1):
        ev = one.evidence
        if ev is None or len(paths) >= MAX_PLOTS or not (ev.signals or ev.message):
            continue
        span = max(ev.end_s - ev.start_s, 0.01)
        pad = max(PAD_S, 0.2 * span)
        a, b = max(ev.start_s - pad, 0.0), min(ev.end_s + pad, end_all + 0.01)
        path = out_dir / f"plot-{i}.png"
        _plot_one(one.check, ev, events, records, (a, b), path)
        paths.append(path)
    return paths


def _plot_one(
    check: Check,
    ev: Evidence,
    events: Sequence[Event],
    records: list[Record],
    window: tuple[float, float],
    path: Path,
) -> None:
    plt = _pyplot()
    a, b = window
    fig, ax = plt.subplots(figsize=(7.5, 2.3))
    colour = COLOURS.get(check.verdict.name, "k")
    for name in ev.signals:
        ref = resolve(name)
        got = samples(records, ref, t0=0.0).between(a, b)
        ax.step(got.t_s, got.values, where="post", lw=1.2, label=f"{ref.signal} [{ref.unit}]")
        if ref.choices:
            ax.set_yticks([raw for raw, _ in ref.choices], [label for _, label in ref.choices])
    if ev.message:
        ref_id = message_id(ev.message)
        times = [r.t_s for r in records if r.can_id == ref_id and a <= r.t_s < b]
        ax.eventplot(times, lineoffsets=0.5, linelengths=0.8, colors="C0")
        ax.set_yticks([])
        ax.set_ylabel(ev.message, fontsize=8)
    ax.axvspan(ev.start_s, ev.end_s, color="0.92", zorder=0)
    if ev.band:
        ax.axhspan(*ev.band, color=colour, alpha=0.12, zorder=0)
    for y in ev.lines:
        ax.axhline(y, color=colour, lw=0.8, ls="--")
    if check.t_s is not None and a <= check.t_s <= b:
        ax.axvline(check.t_s, color=colour, lw=1.6)
    for e in events:
        t, until = e.t_s, e.until_s
        if e.kind == "fault" and until is not None and t < b and until > a:
            ax.axvspan(max(t, a), min(until, b), color="C3", alpha=0.08, zorder=0)
        if a <= t <= b:
            ax.axvline(t, color="C3" if e.kind == "fault" else "0.45", lw=0.8, ls=":")
            ax.annotate(
                e.text[:40], (t, 1.0), xycoords=("data", "axes fraction"), fontsize=6,
                rotation=90, va="top", ha="right", color="0.3",
            )  # fmt: skip
    ax.set_xlim(a, b)
    ax.set_xlabel("t [s from tick 0]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title(f"{check.name}  [{check.verdict.name}]", fontsize=8, color=colour, loc="left")
    if ev.signals:
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


# -- HTML --------------------------------------------------------------------------------
_CSS = """
body{font:14px/1.45 system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px;
color:#1f2328;max-width:1180px}
h1{font-size:22px;margin:0 0 4px}h2{font-size:17px;margin:28px 0 8px}
h3{font-size:15px;margin:20px 0 4px}
table{border-collapse:collapse;width:100%;margin:6px 0 10px}
th,td{border:1px solid #d0d7de;padding:3px 7px;text-align:left;vertical-align:top;font-size:13px}
th{background:#f6f8fa}td.num{text-align:right;font-variant-numeric:tabular-nums}
.v{display:inline-block;color:#fff;border-radius:4px;padding:0 6px;font-weight:600;font-size:12px}
.meta{color:#57606a;font-size:13px}.msg{white-space:pre-wrap;font-family:ui-monospace,monospace;
font-size:12px;background:#fff8c5;padding:6px;border-radius:4px}
img{width:49%;border:1px solid #d0d7de;margin:2px 0;vertical-align:top}
section.test{border-top:1px solid #d0d7de}
"""


def _badge(verdict: str) -> str:
    colour = COLOURS.get(verdict, "#57606a")
    return f'<span class="v" style="background:{colour}">{html.escape(verdict)}</span>'


def _anchor(nodeid: str) -> str:
    return "t-" + "".join(c if c.isalnum() else "-" for c in nodeid)


def _num(x: Any) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return f"{x:.6g}" if math.isfinite(x) else str(x)
    return html.escape(str(x))


def _requirement_rows(
    verdicts: dict[str, tuple[str, list[TestResult]]], reqs: Requirements
) -> list[str]:
    rows = []
    for rid, (verdict, mine) in verdicts.items():
        req = reqs.by_id.get(rid)
        title = html.escape(req.title) if req else "<em>not in the requirements file</em>"
        links = " ".join(
            f'<a href="#{_anchor(t.nodeid)}">{_badge(t.verdict)}</a> '
            f"{html.escape(t.nodeid.split('::')[-1])}"
            for t in mine
        )
        source = html.escape(req.source) if req else ""
        rows.append(
            f"<tr><td><b>{html.escape(rid)}</b></td><td>{title}"
            f'<div class="meta">{source}</div></td><td>{_badge(verdict)}</td>'
            f"<td>{links or EMPTY.get(verdict, '')}</td></tr>"
        )
    return rows


def _test_section(t: TestResult, base: Path, plots: list[Path]) -> str:
    d = t.data
    rows = []
    for i, c in enumerate(d.get("checks", []), start=1):
        rows.append(
            f"<tr><td class=num>{i}</td><td>{html.escape(c['name'])}</td>"
            f"<td>{_badge(c['verdict'])}</td><td class=num>{_num(c.get('measured'))}</td>"
            f"<td>{html.escape(c.get('limit') or '')}</td><td>{html.escape(c.get('unit') or '')}"
            f"</td><td class=num>{_num(c.get('t_s'))}</td><td>{html.escape(c['detail'])}</td></tr>"
        )
    trace = d.get("trace")
    link = ""
    if trace:
        rel = os.path.relpath(trace, base)
        link = f' &middot; trace <a href="{html.escape(rel)}">{html.escape(rel)}</a>'
    faults = ", ".join(d.get("faults") or []) or "none"
    reqs = ", ".join(t.requirements) or "none"
    images = "".join(
        f'<img alt="{html.escape(p.name)}" src="data:image/png;base64,'
        f'{base64.b64encode(p.read_bytes()).decode()}">'
        for p in plots
    )
    msg = f'<div class="msg">{html.escape(t.message)}</div>' if t.message else ""
    table = (
        "<table><tr><th>#</th><th>expectation</th><th>verdict</th><th>measured</th>"
        "<th>limit</th><th>unit</th><th>t [s]</th><th>detail</th></tr>" + "".join(rows) + "</table>"
        if rows
        else "<p class=meta>no expectation was judged</p>"
    )
    return (
        f'<section class="test" id="{_anchor(t.nodeid)}"><h3>{_badge(t.verdict)} '
        f"{html.escape(t.nodeid)}</h3><div class=meta>requirements {html.escape(reqs)} "
        f"&middot; faults {html.escape(faults)} &middot; {t.duration_s:.2f} s{link}</div>"
        f"{msg}{table}{images}</section>"
    )


def write_html(
    tests: list[TestResult],
    reqs: Requirements,
    path: Path,
    *,
    bench: str,
    notes: Sequence[str] = (),
    collected: Mapping[str, Sequence[str]] | None = None,
) -> Path:
    """The report (module docstring), written to ``path``; ``collected``: every test of the
    session (deselected ones too) with its requirement ids."""
    path.parent.mkdir(parents=True, exist_ok=True)
    base = path.parent
    counts: dict[str, int] = {}
    for t in tests:
        counts[t.verdict] = counts.get(t.verdict, 0) + 1
    summary = " ".join(f"{_badge(v)} {n}" for v, n in sorted(counts.items()))
    verdicts = by_requirement(tests, reqs, collected or {})
    uncovered = [rid for rid, (v, _) in verdicts.items() if v == "UNCOVERED"]
    sections = []
    for t in sorted(tests, key=lambda t: (-ORDER.index(t.verdict), t.nodeid)):
        folder = Path(t.folder) if t.folder else None
        plots = sorted(folder.glob("plot-*.png"), key=_plot_no) if folder else []
        sections.append(_test_section(t, base, plots))
    when = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    body = [
        "<!doctype html><html lang=en><head><meta charset=utf-8>",
        f"<title>Bench tests: {html.escape(bench)}</title><style>{_CSS}</style></head><body>",
        f"<h1>Bench tests: {html.escape(bench)}</h1>",
        f"<div class=meta>{html.escape(when)} &middot; {len(tests)} tests &middot; {summary}"
        + (f" &middot; requirements from {html.escape(str(reqs.path))}" if reqs.path else "")
        + "</div>",
        *(f"<p class=meta>{html.escape(n)}</p>" for n in notes),
        "<h2>Requirements</h2>",
        f"<p class=meta>{len(reqs.items)} requirements, {len(uncovered)} not covered by any "
        "test</p>"
        if reqs.items
        else "<p class=meta>no requirements file given (--requirements)</p>",
        "<table><tr><th>requirement</th><th>what</th><th>verdict</th><th>tests</th></tr>",
        *_requirement_rows(verdicts, reqs),
        "</table><h2>Tests</h2>",
        *sections,
        "</body></html>",
    ]
    path.write_text("\n".join(body), encoding="utf-8")
    return path


def _plot_no(p: Path) -> int:
    try:
        return int(p.stem.split("-")[-1])
    except ValueError:
        return 0


def write_summary(
    tests: list[TestResult],
    reqs: Requirements,
    path: Path,
    *,
    bench: str,
    collected: Mapping[str, Sequence[str]] | None = None,
) -> Path:
    """The verdicts as JSON: per test, per requirement (uncovered and not-run ones too)."""
    verdicts = by_requirement(tests, reqs, collected or {})
    data = {
        "bench": bench,
        "tests": [t.to_json() for t in tests],
        "requirements": {rid: v for rid, (v, _) in verdicts.items()},
        "unknown_requirements": sorted(set(verdicts) - set(reqs.by_id)) if reqs.items else [],
    }
    write_json(path, data)
    return path


def load_checks(folder: Path) -> dict[str, object]:
    """A test's ``checks.json`` (empty if it wrote none: a test that did not get its bench)."""
    try:
        data: dict[str, object] = json.loads((folder / "checks.json").read_text())
        return data
    except (OSError, ValueError):
        return {}
