"""Show what recorded sessions hold: duration, keys, counts, rates, metadata, recovery.

``lfd inspect SESSION [SESSION ...]``: each SESSION is an MCAP file or a folder of them
(``*.mcap``, sorted by name). For each file: the duration, the number of messages, and per
key the message kind, count and rate; whether the file was *recovered* (no valid footer: the
recorder was killed and the file was read by scanning its records), how it ended (outcome),
and the ``lfd.session`` metadata (task, demonstration index, initial condition, versions,
...). ``--json`` prints one JSON object ``{"sessions": [...], "errors": [...]}`` instead.

Exit codes: 0 every file was read, 1 at least one could not be read (the error names it),
2 a path does not exist or a folder holds no ``.mcap`` file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_BAD_FILE = 1
EXIT_NO_INPUT = 2
_SHORT = 96  # characters of a metadata value shown in the text output


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd inspect``."""
    parser.add_argument("sessions", nargs="+", type=Path, help="MCAP files or folders of them")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument(
        "--full", action="store_true", help="print every metadata value in full (text output)"
    )
    parser.add_argument(
        "--scan",
        action="store_true",
        help="read by scanning the records even when the footer is valid (cross-check)",
    )


def collect_files(paths: list[Path]) -> tuple[list[Path], list[str]]:
    """The MCAP files named by ``paths`` (folders expanded) and the problems found."""
    files: list[Path] = []
    problems: list[str] = []
    for path in paths:
        if path.is_dir():
            found = sorted(p for p in path.glob("*.mcap") if p.is_file())
            if not found:
                problems.append(f"{path}: no .mcap file in this folder")
            files.extend(found)
        elif path.exists():
            files.append(path)
        else:
            problems.append(f"{path}: no such file or folder")
    return files, problems


def run(args: argparse.Namespace) -> int:
    """Inspect every session named on the command line."""
    from runtime.recording import RecordingError, read_session

    files, problems = collect_files(list(args.sessions))
    summaries: list[dict[str, Any]] = []
    errors: list[dict[str, str]] = []
    for path in files:
        try:
            summaries.append(read_session(path, scan=args.scan).summary())
        except RecordingError as exc:
            errors.append({"path": str(path), "error": str(exc)})
    if args.json:
        payload = {
            "sessions": summaries,
            "errors": errors + [{"path": "", "error": p} for p in problems],
        }
        print(json.dumps(payload, indent=2, default=str))
    else:
        for i, summary in enumerate(summaries):
            if i:
                print()
            print(format_session(summary, full=args.full))
    for problem in problems:
        print(f"lfd inspect: {problem}", file=sys.stderr)
    for error in errors:
        print(f"lfd inspect: {error['error']}", file=sys.stderr)
    if problems:
        return EXIT_NO_INPUT
    return EXIT_BAD_FILE if errors else EXIT_OK


def format_session(s: dict[str, Any], full: bool = False) -> str:
    """The text report of one session summary (:meth:`RecordedSession.summary`)."""
    meta = s["metadata"]
    lines = [f"{s['path']}"]
    state = "RECOVERED (no valid footer; read by scanning)" if s["recovered"] else "complete"
    lines.append(f"  file       {state}, outcome {s['outcome'] or '-'}, {_size(s['size_bytes'])}")
    if s["recovered"] and s.get("truncated_at") is not None:
        lines.append(f"  truncated  at byte {s['truncated_at']}")
    if s.get("corrupt_chunks"):
        lines.append(f"  corrupt    {s['corrupt_chunks']} chunk(s) skipped (bad CRC)")
    end = s["end_metadata"]
    for reason in end.get("missing") or []:
        lines.append(f"  MISSING    {reason}")
    lost = end.get("lost") or {}
    if lost:
        listed = ", ".join(f"{k} {n}" for k, n in lost.items())
        lines.append(f"  lost       {sum(lost.values())} message(s) by seq: {listed}")
    if end.get("stall_count"):
        longest = max((x.get("duration_s", 0) for x in end.get("stalls") or []), default=0)
        lines.append(f"  stalls     {end['stall_count']} of the recorder (longest {longest} s)")
    what = [f"task {meta.get('task') or '-'}"]
    if meta.get("demo_index") is not None:
        what.append(f"demo {meta['demo_index']}")
    if meta.get("initial_condition") is not None:
        ic = ", ".join(f"{x:.4g}" for x in meta["initial_condition"])
        what.append(f"initial condition [{ic}]")
    lines.append(f"  session    {', '.join(what)}")
    lines.append(
        f"  duration   {s['duration_s']:.3f} s, {s['message_count']} messages on "
        f"{len(s['counts'])} keys"
    )
    keys = s.get("keys", {})
    if keys:
        width = max(len(k) for k in keys)
        lines.append(f"  {'key':<{width}}  {'kind':<16} {'count':>8} {'rate_hz':>10}")
        for key, k in keys.items():
            lines.append(
                f"  {key:<{width}}  {k['kind'] or '?':<16} {k['count']:>8} {k['rate_hz']:>10.1f}"
            )
    lines.append("  metadata")
    for key, value in meta.items():
        lines.append(f"    {key} = {_show(value, full)}")
    if s["end_metadata"]:
        lines.append("  end")
        for key, value in s["end_metadata"].items():
            if key != "counts":
                lines.append(f"    {key} = {_show(value, full)}")
    return "\n".join(lines)


def _show(value: Any, full: bool) -> str:
    text = value if isinstance(value, str) else json.dumps(value, default=str)
    if full:
        return text
    first, *rest = text.splitlines() or [""]
    if rest or len(first) > _SHORT:
        return f"{first[:_SHORT]}... ({len(text)} characters, --full or --json for all)"
    return first


def _size(n: int) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} bytes"
