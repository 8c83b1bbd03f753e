"""``trajopt view FILE.rrd``: open a recording in the Rerun viewer, or say how.

* with a display (``$DISPLAY`` / ``$WAYLAND_DISPLAY`` on Linux; always on macOS and
  Windows) it starts the native viewer on the file and waits for it to close;
* ``--web`` serves Rerun's web viewer on this machine (open the printed address in a
  browser; Ctrl-C stops it);
* ``--print`` lists the recording's entities (read back with Rerun's own reader): useful
  without any display;
* without a display and without ``--web``/``--print`` it prints how to view the file and
  exits with 1 (the viewer did not open).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from trajopt.core.errors import ProblemError

#: Port of the web viewer that ``--web`` serves (Rerun's default).
WEB_VIEWER_PORT = 9090
#: Port of the gRPC server that feeds the recording to the web viewer (Rerun's default).
GRPC_PORT = 9876


def web_viewer_url(port: int = WEB_VIEWER_PORT, grpc_port: int = GRPC_PORT) -> str:
    """The address that opens the served recording in the web viewer (without the ``url``
    parameter the viewer shows its welcome screen, not the recording)."""
    return (f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}"
            "%2Fproxy")


def rerun_command() -> list[str]:
    """How to run Rerun's own CLI (the one bundled with the installed rerun-sdk)."""
    return [sys.executable, "-m", "rerun_cli"]


def has_display(env: dict[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a native window can open here."""
    env = dict(os.environ) if env is None else env
    platform = platform or sys.platform
    if platform.startswith(("darwin", "win")):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def how_to_view(path: Path) -> str:
    """The instructions printed when no viewer can open here."""
    return (f"no display here, so the Rerun viewer cannot open. To look at {path}:\n"
            f"  trajopt view {path} --web     serve the web viewer on port {WEB_VIEWER_PORT} "
            f"and open {web_viewer_url()} in a browser (ssh -L 9090:localhost:9090 "
            "-L 9876:localhost:9876 ... from another machine)\n"
            f"  trajopt view {path} --print   list its entities here\n"
            f"  rerun {path}                  on a machine with a display "
            "(pip install rerun-sdk)")


def describe(path: Path) -> str:
    """One line per entity: path, temporal rows with their time span, static components."""
    from trajopt.record.read import read_recording

    lines = []
    for ep, data in sorted(read_recording(path).items()):
        parts = [ep]
        if len(data.times):
            parts.append(f"{len(data.times)} rows, t = {data.times[0]:.4g}..{data.times[-1]:.4g}"
                         " s")
            parts.append(", ".join(sorted(data.temporal)))
        if data.static:
            parts.append("static: " + ", ".join(sorted(data.static)))
        lines.append("  ".join(parts))
    return "\n".join(lines)


def cmd_view(args: argparse.Namespace) -> int:
    """Open, serve or print the recording ``args.file``."""
    path = Path(args.file)
    if not path.is_file():
        raise ProblemError("no such recording", file=path,
                           fix="write one with `trajopt solve FILE --record out.rrd`")
    if args.print:
        print(describe(path))
        return 0
    if args.web:
        print(f"serving the Rerun web viewer for {path}: open "
              f"{web_viewer_url(args.port, args.grpc_port)} (Ctrl-C stops it)",
              file=sys.stderr)
        return subprocess.call(rerun_command() + [
            "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(args.port),
            "--port", str(args.grpc_port), str(path)])
    if not has_display():
        print(how_to_view(path), file=sys.stderr)
        return 1
    return subprocess.call(rerun_command() + [str(path)])


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """Register ``trajopt view`` (called by :mod:`trajopt.cli`)."""
    s = sub.add_parser("view", help="open a Rerun recording (.rrd) in the viewer")
    s.add_argument("file", help="recording written by --record")
    s.add_argument("--web", action="store_true",
                   help="serve Rerun's web viewer here instead of opening a window")
    s.add_argument("--port", type=int, default=WEB_VIEWER_PORT,
                   help="port of the web viewer (with --web)")
    s.add_argument("--grpc-port", type=int, default=GRPC_PORT,
                   help="port of the gRPC server that feeds it the recording (with --web)")
    s.add_argument("--print", action="store_true",
                   help="list the recording's entities instead of opening a viewer")
    s.set_defaults(func=cmd_view)
