"""``trajopt view FILE.rrd``: open a recording in the Rerun viewer, or say how.

* with a display (``$DISPLAY`` / ``$WAYLAND_DISPLAY`` on Linux; always on macOS and
  Windows) it starts the native viewer on the file and waits for it to close;
* ``--web`` serves Rerun's web viewer on this machine, on free ports (or ``--port`` /
  ``--grpc-port``; a port in use is an input error), and prints the address that shows
  this recording once both ports answer; Ctrl-C (or the end of this command, however it
  ends) stops the server;
* ``--print`` lists the recording's entities (read back with Rerun's own reader): useful
  without any display;
* without a display and without ``--web``/``--print`` it prints how to view the file and
  exits with 1 (the viewer did not open).

A file that is not a Rerun recording is an input error (exit 2) in every mode.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO

from trajopt.cli import int_arg, register_subcommand
from trajopt.core.errors import ProblemError

#: Port of the web viewer Rerun serves by default (``--web`` takes a free one instead).
WEB_VIEWER_PORT = 9090
#: Port of Rerun's default gRPC server, which feeds the recording to the web viewer.
GRPC_PORT = 9876
#: Highest TCP port number.
MAX_PORT = 65535
#: How long the web viewer may take to answer on both its ports, seconds.
READY_TIMEOUT_S = 60.0
#: How often to look whether it answers, seconds.
READY_POLL_S = 0.1
#: How long the viewer's process may take to stop once told to, seconds (then killed).
STOP_TIMEOUT_S = 5.0
#: What Rerun logs when a port it should listen on is taken.
PORT_IN_USE = "Address already in use"
#: Terminal colour and style codes (Rerun's log lines carry them).
_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def web_viewer_url(port: int = WEB_VIEWER_PORT, grpc_port: int = GRPC_PORT) -> str:
    """The address that opens the served recording in the web viewer (without the ``url``
    parameter the viewer shows its welcome screen, not the recording)."""
    return (f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}"
            "%2Fproxy")


def free_port(avoid: tuple[int, ...] = ()) -> int:
    """A TCP port of 127.0.0.1 that nothing listens on now (the system's choice)."""
    while True:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in avoid:
            return port


def port_in_use(port: int) -> bool:
    """Whether a server could not listen on ``port`` of 127.0.0.1 now (as Rerun binds:
    with ``SO_REUSEADDR``, so a closed connection's port counts as free)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def _answers(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(READY_POLL_S)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _die_with_parent() -> None:  # pragma: no cover  (runs in the child, before exec)
    """In the viewer's process, before it starts: be sent SIGTERM when this command's
    process ends, however it ends (Linux ``PR_SET_PDEATHSIG``; elsewhere the ``finally``
    of :func:`serve_web` stops it)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def rerun_command() -> list[str]:
    """How to run Rerun's own CLI (the one bundled with the installed rerun-sdk): its
    binary itself where it can be found (``$RERUN_CLI_PATH``, else the ``rerun_cli``
    package's), so that stopping that one process stops the viewer; else ``python -m
    rerun_cli``, a wrapper that runs the binary as its own child."""
    import importlib.util

    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return [override]
    spec = importlib.util.find_spec("rerun_cli")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        binary = Path(folder) / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if binary.is_file() and os.access(binary, os.X_OK):
            return [str(binary)]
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
            f"  trajopt view {path} --web     serve the web viewer here (free ports) and "
            "print the address to open in a browser; from another machine: --port "
            f"{WEB_VIEWER_PORT} --grpc-port {GRPC_PORT} and ssh -L {WEB_VIEWER_PORT}:"
            f"localhost:{WEB_VIEWER_PORT} -L {GRPC_PORT}:localhost:{GRPC_PORT} ...\n"
            f"  trajopt view {path} --print   list its entities here\n"
            f"  rerun {path}                  on a machine with a display "
            "(pip install rerun-sdk)")


def check_recording(path: Path) -> None:
    """Raise :class:`ProblemError` unless ``path`` is a readable Rerun recording file."""
    from trajopt.record.read import not_a_recording

    if not path.is_file():
        raise ProblemError("is a folder, not a recording" if path.is_dir() else
                           "no such recording", file=path,
                           fix="write one with `trajopt solve FILE --record out.rrd`")
    why = not_a_recording(path)
    if why:
        raise ProblemError(why, file=path,
                           fix="name a .rrd file written by --record (or by Rerun)")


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


def print_entities(path: Path) -> None:
    """Print :func:`describe` of ``path``; a recording Rerun cannot read (cut short,
    damaged) is a :class:`ProblemError`."""
    try:
        text = describe(path)
    except Exception as e:  # noqa: BLE001  (Rerun's reader raises RuntimeError, ValueError...)
        raise ProblemError(f"cannot be read as a Rerun recording ({type(e).__name__}: "
                           f"{str(e).splitlines()[0] if str(e) else 'no detail'})",
                           file=path, fix="write it again with --record") from None
    print(text)


def _forward(stream: IO[str], busy: threading.Event, colour: bool) -> None:
    """Copy the viewer's log lines to stderr (without colour codes unless stderr is a
    terminal), noting a port in use."""
    shown = True
    for line in stream:  # read to the end, so the viewer never blocks on a full pipe
        if PORT_IN_USE in line:
            busy.set()
        if shown:
            try:
                sys.stderr.write(line if colour else _ANSI.sub("", line))
                sys.stderr.flush()
            except (OSError, ValueError):  # stderr closed (a reader gone): drop the rest
                shown = False


def _stop(child: subprocess.Popen) -> None:
    if child.poll() is None:
        child.terminate()
        try:
            child.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def _ports(path: Path, args: argparse.Namespace) -> tuple[int, int]:
    """The web viewer's and the gRPC server's ports: as given (each checked free), else
    free ones."""
    given = {"--port": args.port, "--grpc-port": args.grpc_port}
    if args.port is not None and args.port == args.grpc_port:
        raise ProblemError(f"--port and --grpc-port are both {args.port}", file=path,
                           field="--port",
                           fix="give them different ports, or leave them out for free ones")
    for flag, port in given.items():
        if port is not None and port_in_use(port):
            raise ProblemError(f"port {port} of 127.0.0.1 is in use (another viewer, or "
                               "another server)", file=path, field=flag,
                               fix=f"leave {flag} out to take a free port, or name another")
    web = args.port if args.port is not None else free_port((args.grpc_port or 0,))
    grpc = args.grpc_port if args.grpc_port is not None else free_port((web,))
    return web, grpc


def serve_web(path: Path, args: argparse.Namespace) -> int:
    """Serve ``path`` in Rerun's web viewer until Ctrl-C (or SIGTERM, or the viewer's
    own end); the address is printed once both ports answer. Returns the exit code."""
    web, grpc = _ports(path, args)
    colour = sys.stderr.isatty()
    env = dict(os.environ) if colour else dict(os.environ, NO_COLOR="1")
    child = subprocess.Popen(
        rerun_command() + ["--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port",
                           str(web), "--port", str(grpc), str(path)],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, errors="replace", env=env,
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    busy = threading.Event()
    forwarder = threading.Thread(target=_forward, args=(child.stdout, busy, colour),
                                 daemon=True)
    forwarder.start()
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminated) if main_thread else None
    try:
        t0 = time.monotonic()
        while not (_answers(web) and _answers(grpc)):
            if busy.is_set() or child.poll() is not None:
                break
            if time.monotonic() - t0 > READY_TIMEOUT_S:
                print(f"error: the Rerun web viewer did not answer on ports {web} and "
                      f"{grpc} within {READY_TIMEOUT_S:g} s", file=sys.stderr)
                return 1
            time.sleep(READY_POLL_S)
        if busy.is_set():
            raise ProblemError(f"port {web} or {grpc} of 127.0.0.1 was taken while the "
                               "viewer started", file=path, field="--port",
                               fix="run the command again (it takes free ports)")
        if child.poll() is not None:
            forwarder.join(STOP_TIMEOUT_S)
            print(f"error: the Rerun web viewer ended before it served {path} (exit "
                  f"{child.returncode})", file=sys.stderr)
            return 1
        print(f"serving the Rerun web viewer for {path}: open {web_viewer_url(web, grpc)} "
              "(Ctrl-C stops it)", file=sys.stderr, flush=True)
        code = child.wait()
        forwarder.join(STOP_TIMEOUT_S)
        if busy.is_set():
            raise ProblemError(f"port {web} or {grpc} of 127.0.0.1 is in use", file=path,
                               field="--port", fix="run the command again (it takes free "
                               "ports)")
        return 0 if code == 0 else 1
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
        _stop(child)


#: Exit code after SIGTERM (128 + 15, as a shell reports).
EXIT_SIGTERM = 143


def _terminated(signum: int, frame: object) -> None:
    """SIGTERM while serving: leave through ``finally`` (which stops the viewer)."""
    raise SystemExit(EXIT_SIGTERM)


def cmd_view(args: argparse.Namespace) -> int:
    """Open, serve or print the recording ``args.file``."""
    path = Path(args.file)
    check_recording(path)
    if args.print:
        print_entities(path)
        return 0
    if args.web:
        return serve_web(path, args)
    if args.port is not None or args.grpc_port is not None:
        raise ProblemError("--port and --grpc-port are for --web", file=path,
                           field="--port",
                           fix=f"add --web: trajopt view {path} --web")
    if not has_display():
        print(how_to_view(path), file=sys.stderr)
        return 1
    return subprocess.call(rerun_command() + [str(path)])


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """Add ``trajopt view`` to the ``trajopt`` command's subparsers (:data:`SUBCOMMAND`)."""
    s = sub.add_parser("view", help="open a Rerun recording (.rrd) in the viewer")
    s.add_argument("file", help="recording written by --record")
    s.add_argument("--web", action="store_true",
                   help="serve Rerun's web viewer here instead of opening a window")
    s.add_argument("--port", type=int_arg(1, MAX_PORT, "port"),
                   help="port of the web viewer (with --web; default: a free one)")
    s.add_argument("--grpc-port", type=int_arg(1, MAX_PORT, "port"),
                   help="port of the gRPC server that feeds it the recording (with --web; "
                   "default: a free one)")
    s.add_argument("--print", action="store_true",
                   help="list the recording's entities instead of opening a viewer")
    s.set_defaults(func=cmd_view)


SUBCOMMAND = register_subcommand("view", add_subcommand, priority=20)
