"""How long the console takes from `demo` starting to a browser showing the robot; prints one JSON
line.

What an operator waits for: the console is started (`python -m console demo
--seconds 60`) at t0 while a browser is already open at the operator
station, and the figure is t0 to the first screenshot of the page in which
the robot is drawn (robot-blue pixels left of the panel, the condition of
tests/test_console_browsers.py). Along the way: when the demo prints its URL
(the browser navigates then), when the port first accepts connections, when
the three.js canvas exists and when the page says "Connected". The browser's
own launch is timed apart, before t0, since the station's browser is already
running; a cold start of both would add it. Headless Chromium with software
WebGL (the executable and flags of tests/viser_browser.py) is slower than a
station's GPU, so the first frame here is an upper bound. Screenshots take a
while in software rendering: each time is taken when a screenshot returns,
and `screenshot_s` says how long the last one took (the resolution).

    .venv/bin/python scripts/console_startup.py
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # one place for the Chromium executable and its flags
from viser_browser import (  # noqa: E402
    CHROMIUM,
    CHROMIUM_FLAGS,
    canvas_rect,
    drain_lines,
    robot_blue_px,
    stop_demo,
)

WIDTH, HEIGHT = 1280, 800
# the arm far away is ~3000 px; the axes gizmo's blue Z alone ~110 (masked anyway)
ROBOT_MIN_PX = 1000
POLL_S = 0.1
TIMEOUT_S = 120.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _accepts(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.05)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _wait(
    condition, what: str, process: subprocess.Popen, deadline: float, errors: list[str]
) -> None:
    while not condition():
        if process.poll() is not None:
            time.sleep(0.2)  # the rest of its stderr
            raise RuntimeError(
                f"the demo exited (code {process.returncode}) before {what}:\n"
                f"{''.join(errors)[-3000:]}"
            )
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {what} in {TIMEOUT_S:.0f} s")
        time.sleep(0.01)


def peak_rss_mb(pid: int) -> float | None:
    """The process's peak resident memory so far (Linux's VmHWM), in MB."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in status.splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return None


def demo_start_to_first_frame_s(port: int | None = None, recording: Path | None = None) -> dict:
    """Seconds from starting `demo` (on ``recording``, default the shipped one) to the first page
    screenshot with the robot drawn, and the steps between; the console process's peak resident
    memory by then (``demo_peak_rss_mb``: the camera's worker process apart)."""
    from playwright.sync_api import sync_playwright

    port = port or _free_port()
    url = f"http://127.0.0.1:{port}/"
    figures: dict[str, float] = {}
    with sync_playwright() as playwright:
        launched = time.monotonic()
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS
        )
        page = browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        figures["browser_launch_s"] = time.monotonic() - launched
        reports = tempfile.TemporaryDirectory()  # the demo's timing report: not into the repository
        t0 = time.monotonic()
        process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "console",
                "demo",
                "--port",
                str(port),
                "--seconds",
                "60",
                "--report-dir",
                reports.name,
                *(["--recording", str(recording)] if recording is not None else []),
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:

            def since() -> float:
                return time.monotonic() - t0

            deadline = t0 + TIMEOUT_S
            printed, output, errors = threading.Event(), [], []
            threading.Thread(
                target=drain_lines,
                args=(process.stdout, output, printed, f"open {url}"),
                daemon=True,
            ).start()
            threading.Thread(target=drain_lines, args=(process.stderr, errors), daemon=True).start()
            # the port opens before the URL line (the scene is built in between): both are worth
            # knowing
            _wait(lambda: _accepts(port), "open port", process, deadline, errors)
            figures["demo_start_to_port_s"] = since()
            _wait(printed.is_set, "URL line", process, deadline, errors)
            figures["demo_start_to_url_s"] = since()
            page.goto(url, wait_until="commit", timeout=TIMEOUT_S * 1000)
            page.wait_for_selector("canvas[data-engine^='three.js']", timeout=TIMEOUT_S * 1000)
            figures["demo_start_to_canvas_s"] = since()
            while True:
                started = time.monotonic()
                png = page.screenshot()
                figures["screenshot_s"] = time.monotonic() - started
                if "demo_start_to_connected_s" not in figures and page.evaluate(
                    "document.body.innerText.includes('Connected')"
                ):
                    figures["demo_start_to_connected_s"] = since()
                if robot_blue_px(png, canvas_rect(page)[0]) > ROBOT_MIN_PX:
                    figures["demo_start_to_first_frame_s"] = since()
                    rss = peak_rss_mb(process.pid)
                    if rss is not None:
                        figures["demo_peak_rss_mb"] = rss
                    break
                if time.monotonic() > deadline:
                    raise TimeoutError(f"the robot was not drawn in {TIMEOUT_S:.0f} s")
                time.sleep(POLL_S)
        finally:
            browser.close()
            stop_demo(process)
            reports.cleanup()
    first = ("demo_start_to_first_frame_s", "demo_start_to_url_s")  # the headline figures first
    return {
        key: round(figures[key], 3) for key in (*first, *(k for k in figures if k not in first))
    }


if __name__ == "__main__":
    print(json.dumps(demo_start_to_first_frame_s()))
