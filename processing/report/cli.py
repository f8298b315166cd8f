"""``touchrig report SESSION.mcap [--contact CONTACT.mcap] [--out DIR] [--json]``.

Writes ``report.html``, ``metrics.json`` and one CSV per comparison into ``DIR`` (default
``SESSION.report/`` beside the session); the last line of standard output is the path of
``report.html``. Exit codes: 0 written; 2 bad input (no such session or contact file, or a
file that cannot be read as a session).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "default_out", "main_report"]


def default_out(session: str | Path) -> Path:
    """Default output folder: ``SESSION.report`` beside the session file."""
    p = Path(session)
    return p.with_name(p.stem + ".report")


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``report`` on the ``touchrig`` subparsers."""
    p: argparse.ArgumentParser = sub.add_parser(
        "report", help="validation report of a session: report.html, metrics.json, CSVs")
    p.add_argument("session", help="session .mcap file")
    p.add_argument("--contact", help="the camera's contact attributes (default: "
                   "SESSION.contact.mcap beside the session, computed when missing)")
    p.add_argument("--out", help="output folder (default: SESSION.report beside the session)")
    p.add_argument("--json", action="store_true",
                   help="print metrics.json's comparisons summary as JSON before the path")
    p.set_defaults(func=main_report)
    return p


def main_report(args: argparse.Namespace) -> int:
    """Run ``touchrig report``; returns the exit code."""
    from processing.report.build import build_report, verdict

    session = Path(args.session)
    if not session.is_file():
        print(f"touchrig: {session}: no such session file", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else default_out(session)
    try:
        res = build_report(session, out, contact_path=args.contact,
                           progress=lambda s: print(s, file=sys.stderr))
    except FileNotFoundError as err:
        print(f"touchrig: report: {err}", file=sys.stderr)
        return 2
    except ValueError as err:  # not an MCAP session
        print(f"touchrig: report: {session} cannot be read as a session: {err}",
              file=sys.stderr)
        return 2
    for c in res.metrics["comparisons"]:
        print(f"{c['id']}: {verdict(c)}", file=sys.stderr)
    timing = ", ".join(f"{k} {v:.2f} s" for k, v in res.timings_s.items())
    print(f"report written in {sum(res.timings_s.values()):.1f} s ({timing})", file=sys.stderr)
    if args.json:
        print(json.dumps({"report": str(res.html), "metrics": str(res.metrics_json),
                          "csv": [str(p) for p in res.csv],
                          "comparisons": [{k: c[k] for k in (
                              "id", "name", "attribute", "reference", "measured", "units",
                              "tolerance", "within_tolerance", "status", "problem")}
                              for c in res.metrics["comparisons"]]}, indent=1))
    print(res.html, flush=True)
    return 0
