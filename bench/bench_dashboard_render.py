"""The dashboard's page rate in a headless software-rendered browser, under browser settings
side by side: how often the page shows a new simulator state (frames of the robot), how late,
and where the CPU goes (Chromium's GPU process, its page, the dashboard).

A simulator, a skill server and `rsds dashboard` run on a private port (real processes); a
client executes the built-in `geodesic` skill back and forth between two goals the whole time,
so the robot always moves and the dashboard sends its 40 updates a second. For each setting a
fresh Chromium (Debian's package, through Playwright, SwiftShader WebGL as in
tests/apps/test_dashboard.py) opens the page and records, at each change of the status block,
the browser's clock and the `stamp` of the state it shows (the status goes in the same viser
message window as the robot's pose, applied in the page's next rendered frame).

Settings: `default` is the browser test's; `no_msaa` turns WebGL's multisampling off (Chromium
switch `--webgl-msaa-sample-count=0`); `half_dpr` renders the canvas at half the pixel ratio
(viser's `?fixedDpr=0.5`); `no_msaa_half_dpr` both. Prints one JSON object (each setting's
figures also go to stderr as they come).

    .venv/bin/python bench/bench_dashboard_render.py [--seconds 10] [--settings default no_msaa]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
import urllib.request

import numpy as np
from _stack import REPO, cpu_seconds, private_stack

from services.launcher import free_port

CHROMIUM = "/usr/bin/chromium"
BASE_ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
SETTINGS = {  # name: (extra Chromium switches, the page's query string)
    "default": ([], ""),
    "no_msaa": (["--webgl-msaa-sample-count=0"], ""),
    "half_dpr": ([], "?fixedDpr=0.5"),
    "no_msaa_half_dpr": (["--webgl-msaa-sample-count=0"], "?fixedDpr=0.5"),
}
VIEWPORT = {"width": 1280, "height": 800}  # px, as the browser test
GOALS = ((0.45, -0.25, 0.35), (0.45, 0.25, 0.35))  # m: a run of about 2 s between them
HAND_DOWN = (1.0, 0.0, 0.0, 0.0)
WARM_UP_S = 3.0  # s of the page before recording (its first frames compile shaders)
STARTUP_S = 180  # s for the services and the dashboard to come up on a loaded machine

TIMING_JS = (REPO / "apps" / "dashboard" / "page_timing.js").read_text()


def chromium_processes() -> dict[int, str]:
    """pid: process type ("browser", "gpu-process", "renderer", ...) of every Chromium now."""
    out = {}
    for pid in os.listdir("/proc"):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        # a child of Chromium rewrites its command line as one string, separated by spaces
        args = b" ".join(cmd).split()
        if args and args[0].endswith(b"chromium"):
            kind = next((a.split(b"=", 1)[1].decode() for a in args if a.startswith(b"--type=")),
                        "browser")
            out[int(pid)] = kind
    return out


def cpu_by_kind(pids: dict[int, str]) -> dict[str, float]:
    total: dict[str, float] = {}
    for pid, kind in pids.items():
        try:
            total[kind] = total.get(kind, 0.0) + cpu_seconds(pid)
        except OSError:
            pass  # gone
    return total


def wait_for_page(url: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            urllib.request.urlopen(url, timeout=2).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the dashboard at {url} did not answer in {timeout:g} s"
                                   ) from None
            time.sleep(0.5)


def keep_moving(stop: threading.Event, ended: list) -> None:
    """Execute `geodesic` between the two goals until ``stop``; ``ended`` gets each status."""
    from clients import Pose, SkillClient

    with SkillClient(timeout=10.0) as client:
        while not stop.is_set():
            goal = Pose(GOALS[len(ended) % 2], HAND_DOWN)
            ended.append(client.execute("geodesic", goal).result(timeout=60).status)


def measure(playwright, url: str, name: str, seconds: float, dashboard_pid: int) -> dict:
    switches, query = SETTINGS[name]
    browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                         args=BASE_ARGS + switches)
    try:
        page = browser.new_page(viewport=VIEWPORT)
        received: list[float] = []  # time.monotonic() of each websocket message to the page
        page.on("websocket", lambda ws: ws.on(
            "framereceived", lambda _frame: received.append(time.monotonic())))
        page.goto(url + query)
        page.wait_for_function(
            "() => { const el = document.getElementById('rsds-status');"
            " return el && el.dataset.stamp; }", timeout=STARTUP_S * 1000)
        time.sleep(WARM_UP_S)
        pids = chromium_processes()
        cpu0, dash0, t0 = cpu_by_kind(pids), cpu_seconds(dashboard_pid), time.monotonic()
        page.evaluate(TIMING_JS)
        time.sleep(seconds)
        shown = np.array(page.evaluate("window.__rsds"), dtype=float)
        span = time.monotonic() - t0
        messages = sum(t0 <= t <= t0 + seconds for t in received)
        cpu1, dash1 = cpu_by_kind(pids), cpu_seconds(dashboard_pid)
    finally:
        browser.close()
    latency_ms = shown[:, 0] - shown[:, 1] * 1e3
    return {"setting": name, "switches": switches, "query": query, "seconds": round(span, 1),
            "messages_per_s": round(messages / seconds, 1), "frames_shown": len(shown),
            "frames_per_s": round((len(shown) - 1) * 1e3 / (shown[-1, 0] - shown[0, 0]), 2),
            "latency_ms_p50": round(float(np.median(latency_ms)), 1),
            "latency_ms_p95": round(float(np.percentile(latency_ms, 95)), 1),
            "cpu_cores": {kind: round((cpu1.get(kind, 0) - cpu0.get(kind, 0)) / span, 2)
                          for kind in sorted(cpu1)},
            "dashboard_cpu_cores": round((dash1 - dash0) / span, 3),
            "load_average": os.getloadavg()[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="recorded per setting")
    parser.add_argument("--settings", nargs="+", choices=sorted(SETTINGS),
                        default=list(SETTINGS))
    args = parser.parse_args()
    if not os.access(CHROMIUM, os.X_OK):
        sys.exit(f"{CHROMIUM} not found: `make browser` installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    port = free_port()
    dashboard = [sys.executable, "-m", "apps.cli", "dashboard", "--port", str(port)]
    sim = [sys.executable, "-m", "apps.cli", "serve", "sim"]
    pids: list[int] = []
    stop = threading.Event()
    results: list[dict] = []
    with private_stack(sim, dashboard, pids=pids):
        from clients import SkillClient

        with SkillClient(timeout=10.0) as client:
            client.wait_for("skill_server", "sim", timeout=STARTUP_S)
        url = f"http://127.0.0.1:{port}/"
        wait_for_page(url, STARTUP_S)
        ended: list[str] = []
        mover = threading.Thread(target=keep_moving, args=(stop, ended), daemon=True)
        mover.start()
        try:
            with sync_playwright() as playwright:
                for name in args.settings:
                    before = len(ended)
                    figures = measure(playwright, url, name, args.seconds, pids[2])
                    if not mover.is_alive():
                        sys.exit("the executions stopped: the robot did not move throughout")
                    figures["executions_ended"] = len(ended) - before
                    results.append(figures)
                    print(json.dumps(figures), file=sys.stderr, flush=True)  # as it goes
        finally:
            stop.set()
            mover.join(70)
    print(json.dumps({"settings": results, "viewport": VIEWPORT,
                      "statuses": sorted(set(ended))}))


if __name__ == "__main__":
    main()
