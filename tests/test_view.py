"""``trajopt view`` (issue 24.7, 28.5): ``--web`` can run twice (free ports, the address
printed is this recording's, a busy port is exit 2, the viewer ends with the command
however it ends, no colour codes when piped), and every bad input is exit 2 in one line."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from trajopt.cli import main

ROOT = Path(__file__).resolve().parents[1]
#: Bound on waiting for a viewer to start or stop (a guard against a hang, not a timing
#: assertion: the events come within a second or two).
WAIT_S = 60.0


@pytest.fixture(scope="module")
def rrd(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("view") / "run.rrd"
    assert main(["solve", "head_on_2", "--record", str(path), "--json"]) == 0
    return path


@pytest.fixture
def no_viewer(monkeypatch):
    def started(*a, **k):
        raise AssertionError("the viewer was started")

    monkeypatch.setattr("trajopt.cli.record.subprocess.Popen", started)
    monkeypatch.setattr("trajopt.cli.record.subprocess.call", started)


@pytest.mark.parametrize("flag", ["--port", "--grpc-port"])
@pytest.mark.parametrize("value", ["99999", "0", "-1", "http"])
def test_a_port_out_of_range_is_exit_2(rrd, capsys, no_viewer, flag, value):
    with pytest.raises(SystemExit) as e:
        main(["view", str(rrd), "--web", flag, value])
    assert e.value.code == 2
    assert f"argument {flag}: '{value}' is not a port (1..65535)" in capsys.readouterr().err


@pytest.mark.parametrize("flag", ["--port", "--grpc-port"])
def test_a_busy_port_is_exit_2_before_the_viewer_starts(rrd, capsys, no_viewer, flag):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        assert main(["view", str(rrd), "--web", flag, str(busy)]) == 2
    err = capsys.readouterr().err
    assert f"field '{flag}': port {busy} of 127.0.0.1 is in use" in err and "fix:" in err


def test_ports_that_cannot_be_used_together_are_exit_2(rrd, capsys, no_viewer):
    assert main(["view", str(rrd), "--web", "--port", "40000", "--grpc-port", "40000"]) == 2
    assert "are both 40000" in capsys.readouterr().err
    assert main(["view", str(rrd), "--port", "40000"]) == 2  # without --web
    assert "are for --web" in capsys.readouterr().err


@pytest.mark.parametrize("content, words", [
    (b"", "is empty, not a Rerun recording"),
    (b"family = 'positions'\n", "is not a Rerun recording"),
])
@pytest.mark.parametrize("mode", [["--print"], ["--web"], []])
def test_a_file_that_is_no_recording_is_exit_2_in_every_mode(tmp_path, capsys, no_viewer,
                                                             content, words, mode):
    f = tmp_path / "x.rrd"
    f.write_bytes(content)
    assert main(["view", str(f), *mode]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [err[-1]] and err[-1].startswith(f"error: {f}: ") and words in err[-1], err


def test_a_recording_cut_short_is_exit_2_when_printed(rrd, tmp_path, capsys):
    f = tmp_path / "cut.rrd"
    f.write_bytes(rrd.read_bytes()[:3000])
    assert main(["view", str(f), "--print"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"error: {f}: cannot be read as a Rerun recording"), err


def test_a_folder_or_a_missing_file_is_exit_2(tmp_path, capsys, no_viewer):
    assert main(["view", str(tmp_path)]) == 2
    assert "is a folder, not a recording" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "missing.rrd"), "--print"]) == 2
    assert "no such recording" in capsys.readouterr().err


def _answers(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1.0)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _start(rrd: Path) -> tuple[subprocess.Popen, int, int, list[str]]:
    """``trajopt view RRD --web`` with stderr piped; waits for its "serving" line."""
    p = subprocess.Popen([sys.executable, "-m", "trajopt.cli", "view", str(rrd), "--web"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    lines: list[str] = []
    while True:
        line = p.stderr.readline()
        assert line, lines  # the command ended before serving
        lines.append(line)
        m = re.search(r"serving the Rerun web viewer for (\S+): open http://127\.0\.0\.1:"
                      r"(\d+)/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)%2Fproxy", line)
        if m:
            assert m.group(1) == str(rrd)
            return p, int(m.group(2)), int(m.group(3)), lines


def _until(predicate, what: str) -> None:
    t0 = time.monotonic()
    while not predicate():
        assert time.monotonic() - t0 < WAIT_S, what
        time.sleep(0.1)


def test_two_web_viewers_serve_on_their_own_ports_and_end_with_their_command(rrd):
    first = second = None
    try:
        first, web1, grpc1, lines1 = _start(rrd)
        second, web2, grpc2, lines2 = _start(rrd)
        assert len({web1, grpc1, web2, grpc2}) == 4  # each its own free ports
        for port in (web1, grpc1, web2, grpc2):
            assert _answers(port)  # the printed address is served when it is printed
        for line in lines1 + lines2:  # piped: Rerun's log lines without colour codes
            assert "\x1b[" not in line, line
        first.send_signal(signal.SIGTERM)
        assert first.wait(WAIT_S) == 128 + signal.SIGTERM
        _until(lambda: not _answers(web1) and not _answers(grpc1),
               "the first viewer still serves after its command ended")
        assert _answers(web2) and _answers(grpc2)
        second.kill()  # SIGKILL: no chance to clean up; the viewer is told by the kernel
        second.wait(WAIT_S)
        _until(lambda: not _answers(web2) and not _answers(grpc2),
               "the second viewer still serves after its command was killed")
    finally:
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
