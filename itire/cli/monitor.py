"""``itire monitor``: a live terminal view of the logger's status file (per-wheel loads, rates, alerts).

Reads the JSON status document the service replaces every second (:mod:`itire.service.status`;
under systemd ``/var/lib/itire/status.json``) and redraws it every ``--interval`` seconds: one
line per wheel (frames/s, gaps, revolutions/s, the last fused and smoothed Fz/Fx, speed, open
alerts) and the list of open alerts. On a terminal it redraws in place (ANSI home + clear);
otherwise it prints one frame per refresh. A status older than ``--stale`` seconds is shown as
STALE (the service is not running or hung). Ctrl-C ends it (exit 0).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

CLEAR = "\x1b[H\x1b[2J"
BOLD, RED, YELLOW, RESET = "\x1b[1m", "\x1b[31m", "\x1b[33m", "\x1b[0m"


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "monitor",
        help="live terminal view of the running logger (loads per wheel, alerts)",
        description="Show the running logger's per-wheel loads, rates and open alerts, refreshed live.",
    )
    p.add_argument("--status", type=Path, metavar="FILE", help="status file (default: the state directory's)")
    p.add_argument("--interval", type=float, default=1.0, metavar="S", help="refresh period (default 1 s)")
    p.add_argument("--count", type=int, metavar="N", help="stop after N refreshes")
    p.add_argument("--stale", type=float, default=5.0, metavar="S", help="status age shown as STALE (5 s)")
    p.set_defaults(func=run)


def default_path() -> Path:
    state = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    if state:
        return Path(state) / "status.json"
    system = Path("/var/lib/itire/status.json")
    if system.exists():
        return system
    return Path("status.json")


def read_status_strict(path: Path) -> dict | None:
    """The status document; None when there is none yet; InputError when it is not one."""
    import json

    from itire.errors import InputError
    from itire.schema import read_text

    if not Path(path).exists():
        return None
    text = read_text(path, "the status file", InputError)
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise InputError(f"{path}: not an itire status document: not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: not an itire status document: expected a JSON object")
    return check_status(doc, path)


def check_status(doc: dict | None, path: Path) -> dict | None:
    """The status document with the types :func:`render` relies on, or InputError naming the key."""
    if doc is None:
        return None
    from pydantic import BaseModel, ConfigDict

    from itire.schema import validate

    open_ = ConfigDict(extra="allow", strict=True)  # render formats the values as they are: "0" is no number

    class _Last(BaseModel):
        model_config = open_
        revolution: int | None = None
        fz_n: float | None = None
        fz_smooth_n: float | None = None
        fx_n: float | None = None
        fx_smooth_n: float | None = None
        speed_mps: float | None = None

    class _Rule(BaseModel):
        model_config = open_
        rule: str = ""
        severity: str = ""
        wheel: str = ""
        count: int = 0
        message: str = ""

    class _Wheel(BaseModel):
        model_config = open_
        frames_per_s: float = 0.0
        gaps: int = 0
        revolutions_per_s: float = 0.0
        last: _Last | None = None
        alerts: list[_Rule] = []

    class _Status(BaseModel):
        model_config = open_
        time: float | None = None
        state: str = "?"
        uptime_s: float | None = None
        counters: dict[str, float] = {}
        writer: dict[str, float | bool | str | None] = {}
        wheels: dict[str, _Wheel] | None = None
        alerts: list[_Rule] | None = None
        message: str | None = None

    validate(_Status, doc, f"{path}: not an itire status document")
    return doc


def _num(v, fmt: str, dash: str = "-") -> str:
    return dash if v is None else format(v, fmt)


def render(doc: dict | None, path: Path, now: float, stale_s: float, colour: bool) -> str:
    """The text of one frame (pure: tested without a terminal)."""
    b, r, y, z = (BOLD, RED, YELLOW, RESET) if colour else ("", "", "", "")
    lines = [f"{b}itire monitor{z}  {path}  {time.strftime('%H:%M:%S', time.localtime(now))}"]
    if doc is None:
        lines.append(f"{y}no status yet (is the logger running?){z}")
        return "\n".join(lines) + "\n"
    age = now - float(doc.get("time") or 0.0)
    state = doc.get("state", "?")
    flag = f"  {r}STALE ({age:.0f} s old){z}" if age > stale_s and state == "running" else ""
    lines.append(
        f"session {doc.get('session')}  state {b}{state}{z}  source {doc.get('source')}  "
        f"uptime {_num(doc.get('uptime_s'), '.0f')} s{flag}"
    )
    c = doc.get("counters", {})
    w = doc.get("writer", {})
    lines.append(
        f"frames {c.get('frames_received', 0)}  "
        f"dropped {c.get('queue_dropped', 0)}+{c.get('blocks_dropped', 0)}  "
        f"revolutions {c.get('revolutions', 0)}  committed rows {w.get('committed_revolutions', 0)}  "
        f"db buffer {w.get('buffered', 0)}{'  ' + r + 'DB FAILING' + z if w.get('failing') else ''}"
    )
    lines.append("")
    hdr = (
        f"{'wheel':<12}{'frames/s':>9}{'gaps':>6}{'rev/s':>7}{'rev':>6}{'Fz N':>8}{'Fz~ N':>8}"
        f"{'Fx N':>8}{'Fx~ N':>8}{'km/h':>7}  alerts"
    )
    lines.append(b + hdr + z)
    for name, wd in (doc.get("wheels") or {}).items():
        last = wd.get("last") or {}
        speed = last.get("speed_mps")
        al = ", ".join(a.get("rule", "") for a in wd.get("alerts", []))
        lines.append(
            f"{name:<12}{wd.get('frames_per_s', 0):>9.0f}{wd.get('gaps', 0):>6}"
            f"{wd.get('revolutions_per_s', 0):>7.1f}"
            f"{_num(last.get('revolution'), 'd'):>6}{_num(last.get('fz_n'), '.0f'):>8}"
            f"{_num(last.get('fz_smooth_n'), '.0f'):>8}{_num(last.get('fx_n'), '+.0f'):>8}"
            f"{_num(last.get('fx_smooth_n'), '+.0f'):>8}"
            f"{_num(None if speed is None else speed * 3.6, '.1f'):>7}"
            f"  {r + al + z if al else ''}"
        )
    lines.append("")
    alerts = doc.get("alerts") or []
    lines.append(f"{b}open alerts: {len(alerts)}{z}")
    for a in alerts:
        col = r if a.get("severity") == "critical" else y
        lines.append(f"  {col}{a.get('severity', ''):<8}{z} {a.get('rule', ''):<20} {a.get('wheel', ''):<10} "
                     f"x{a.get('count', 0):<4} {a.get('message', '')}")  # fmt: skip
    if doc.get("message"):
        lines.append(f"{r}{doc['message']}{z}")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    from itire.errors import InputError

    if not args.interval > 0:
        raise InputError(f"--interval: must be > 0, got {args.interval}")
    path = args.status or default_path()
    out = sys.stdout
    tty = out.isatty()
    n = 0
    try:
        while args.count is None or n < args.count:
            frame = render(read_status_strict(path), path, time.time(), args.stale, colour=tty)
            out.write((CLEAR if tty else "") + frame + ("" if tty else "\n"))
            out.flush()
            n += 1
            if args.count is not None and n >= args.count:
                break
            time.sleep(args.interval)  # the refresh period of the display
    except KeyboardInterrupt:
        pass
    return 0
