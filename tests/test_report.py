"""trajopt report (issue 13): the page's numbers, its files, and two browser tests in
headless Chromium (Debian's chromium + chromedriver, driven by selenium): the report page
loads without console errors and shows its plots; ``trajopt view --web`` serves a page
whose viewer canvas appears. With CI=true a missing Chromium fails the browser tests;
elsewhere they skip, saying why."""

from __future__ import annotations

import functools
import http.server
import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from trajopt import cli
from trajopt.sweep.report import METRICS, series, variables, write_report

SWEEP = """
name = "report_test"
description = "relax against the consensus baseline on tiny antipodal swaps"
methods = ["relax", "consensus"]
[[generate]]
family = "positions"
name = "antipodal"
kind = "antipodal"
n = 2
[grid]
"generate.n" = [2, 3]
"""

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("report")
    f = tmp / "report_test.toml"
    f.write_text(SWEEP)
    assert cli.main(["sweep", str(f), "--serial", "--out", str(tmp / "out"), "--report"]) == 0
    assert (tmp / "out" / "report.html").is_file()
    return tmp / "out"


def test_the_page_holds_the_plots_the_counts_and_the_failures(sweep_dir):
    page = write_report(sweep_dir)
    text = page.read_text()
    pngs = sorted((sweep_dir / "plots").glob("*.png"))
    # one variable (generate.n), four metrics; consensus plans no avoidance and collides,
    # so it has no reached run for path ratio or makespan, but relax does
    assert len(pngs) == 4
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        assert f'src="plots/{png.name}"' in text
    assert text.count("<img ") == 4
    assert "Success rate against generate.n" in text
    # failures: the two consensus runs, each linking its result folder
    links = re.findall(r'href="(runs/[0-9a-f]{16}/summary.json)"', text)
    assert len(links) == 2 and all((sweep_dir / link).is_file() for link in links)
    assert "Failures (2 of 4 runs did not reach)" in text


def test_the_plotted_numbers_are_the_table_s(sweep_dir):
    from trajopt.sweep import read_table

    rows = read_table(sweep_dir)
    assert variables(rows, ["generate.n"]) == ["generate.n"]
    success = next(m for m in METRICS if m[0] == "success_rate")
    xs, lines = series(rows, "generate.n", success)
    assert xs == [2, 3]
    assert lines == {"relax": [(2, 1.0), (3, 1.0)], "consensus": [(2, 0.0), (3, 0.0)]}
    ratio = next(m for m in METRICS if m[0] == "path_ratio")
    _, lines = series(rows, "generate.n", ratio)
    assert lines["consensus"] == []  # no reached run to measure
    expect = {r["generate.n"]: r["path_ratio"] for r in rows if r["method"] == "relax"}
    assert lines["relax"] == [(2, expect[2]), (3, expect[3])]


def test_a_rejected_run_is_neither_a_success_nor_a_failure():
    """The NLP declines teams over 40 vehicles: those runs must not plot as a 0 success
    rate (nor count in the wall time), while a run that ran and failed does count."""
    rows = [
        {"method": "nlp", "generate.n": 11, "status": "reached", "message": "",
         "solve_wall_s": 2.0},
        {"method": "nlp", "generate.n": 11, "status": "error", "message": "Ipopt: fail",
         "solve_wall_s": 4.0},
        {"method": "nlp", "generate.n": 100, "status": "error",
         "message": "rejected: 100 vehicles are more than the NLP takes (40)",
         "solve_wall_s": 0.0},
    ]
    success = next(m for m in METRICS if m[0] == "success_rate")
    wall = next(m for m in METRICS if m[0] == "wall_time")
    assert series(rows, "generate.n", success) == ([11, 100], {"nlp": [(11, 0.5)]})
    assert series(rows, "generate.n", wall) == ([11, 100], {"nlp": [(11, 3.0)]})


def test_a_folder_without_a_table_is_an_input_error(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "results.parquet" in capsys.readouterr().err


@pytest.mark.parametrize("damage, words", [
    ("cut", "not a readable Parquet table"),
    ("empty", "not a readable Parquet table"),
    ("foreign", "not a trajopt sweep table (no column run, key, method, status)"),
])
def test_a_damaged_table_is_an_input_error_naming_it(sweep_dir, tmp_path, capsys, damage,
                                                     words):
    import pyarrow as pa
    import pyarrow.parquet as pq

    d = tmp_path / "copy"
    shutil.copytree(sweep_dir, d)
    table = d / "results.parquet"
    if damage == "cut":
        table.write_bytes(table.read_bytes()[: table.stat().st_size // 2])
    elif damage == "empty":
        table.write_bytes(b"")
    else:
        pq.write_table(pa.table({"a": [1, 2]}), table)
    assert cli.main(["report", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {table}: ") and words in err and "fix:" in err, err
    assert err.count("\n") == 1


def test_a_damaged_sweep_json_does_not_stop_the_report(sweep_dir, tmp_path, capsys):
    d = tmp_path / "copy"
    shutil.copytree(sweep_dir, d)
    for text in ("[1, 2]", '{"axes": 3}', "not json"):
        (d / "sweep.json").write_text(text)
        assert cli.main(["report", str(d)]) == 0, capsys.readouterr().err
        assert "Failures (2 of 4 runs did not reach)" in (d / "report.html").read_text()


# -- headless Chromium -----------------------------------------------------------------------

def _chromium_or_skip() -> None:
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).exists()]
    if missing:
        why = (f"{', '.join(missing)} missing: apt-get install chromium chromium-driver "
               "(.ci/run does)")
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(why)
        pytest.skip(why)


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium under chromedriver; every host but 127.0.0.1 resolves to nothing,
    so the pages reach only this machine."""
    _chromium_or_skip()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="trajopt-chromium-")
    for a in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
              "--no-first-run", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
              "--window-size=1400,1000", "--host-resolver-rules=MAP * ~NOTFOUND , "
              "EXCLUDE 127.0.0.1"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=opts, service=Service(CHROMEDRIVER))
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _errors(driver) -> list[str]:
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


def _not_blank(png: bytes) -> None:
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png), format="png")
    assert img.shape[0] > 100 and img.shape[1] > 100
    colours = np.unique((img[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert img[..., :3].std() > 0.02 and len(colours) > 50, "the screenshot is blank"


@pytest.fixture
def served(sweep_dir):
    """The sweep folder over HTTP on 127.0.0.1 (a free port)."""
    write_report(sweep_dir)
    handler = functools.partial(_QuietHandler, directory=str(sweep_dir))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # no request lines in the test output
        pass


def test_the_report_page_loads_without_console_errors_and_shows_its_plots(browser, served):
    browser.get_log("browser")  # drop what an earlier page logged
    browser.get(f"{served}/report.html")
    state = browser.execute_script(
        "return [document.readyState, Array.from(document.images).map("
        "i => i.complete && i.naturalWidth > 0), document.body.innerText]")
    ready, images, text = state
    assert ready == "complete"
    assert len(images) == 4 and all(images), images
    assert "Sweep report_test" in text and "Success rate against generate.n" in text
    assert "Failures (2 of 4 runs did not reach)" in text
    assert _errors(browser) == []
    _not_blank(browser.get_screenshot_as_png())
    # a failure's link opens its result folder's summary
    href = browser.execute_script(
        "return Array.from(document.links).map(a => a.href).find(h => h.endsWith("
        "'summary.json'))")
    with urllib.request.urlopen(href, timeout=10) as r:
        assert b'"status": "collided"' in r.read()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_trajopt_view_web_serves_a_viewer_whose_canvas_appears(browser, tmp_path):
    rec = tmp_path / "run.rrd"
    assert cli.main(["solve", "head_on_2", "--record", str(rec), "--json"]) == 0
    port, grpc = _free_port(), _free_port()
    while grpc == port:
        grpc = _free_port()
    p = subprocess.Popen([sys.executable, "-m", "trajopt.cli", "view", str(rec), "--web",
                          "--port", str(port), "--grpc-port", str(grpc)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)  # the rerun child in the same group
    try:
        lines = []
        url = None
        while url is None:  # Rerun's own log lines come first
            lines.append(p.stderr.readline())
            assert lines[-1], lines
            url = re.search(r"open (http://127\.0\.0\.1:\S+)", lines[-1])
        t0 = time.time()
        while not (_listening(port) and _listening(grpc)) and time.time() - t0 < 60:
            assert p.poll() is None, p.stderr.read()
            time.sleep(0.2)
        browser.get_log("browser")
        browser.get(url.group(1))
        size = None
        while time.time() - t0 < 90:
            size = browser.execute_script(
                "const c = document.querySelector('canvas');"
                "return c ? [c.width, c.height] : null")
            if size and size[0] > 0:
                break
            time.sleep(0.5)
        assert size and size[0] > 100 and size[1] > 100, size
        while True:  # the viewer draws its first frames
            try:
                _not_blank(browser.get_screenshot_as_png())
                break
            except AssertionError:
                if time.time() - t0 > 90:
                    raise
                time.sleep(0.5)
        # the viewer's page asks two hosts of the internet for a web font and its examples
        # list; here they resolve to nothing by design. Any other error is the viewer's.
        errors = [e for e in _errors(browser)
                  if not re.match(r"https://(fonts\.googleapis\.com|app\.rerun\.io)/", e)
                  and "TypeError: Failed to fetch" not in e]
        assert errors == []
    finally:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
