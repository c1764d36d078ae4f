"""`rsds dashboard` in a real browser: headless Chromium (the distribution's package) driven by
Playwright, against a real skill server and simulator on a private port, the dashboard a
subprocess. Everything is done through the page (its buttons and fields) and checked in the
page's own status and, independently, from a client of the cell."""

from __future__ import annotations

import json
import shutil
import threading
import time

import numpy as np
import pytest

from services.launcher import free_port
from tests.conftest import REPO, wait_until

CHROMIUM = "/usr/bin/chromium"  # Debian's chromium package (make test-deps / .ci/run install it)
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
OUT = REPO / "out" / "dashboard"
START_TIMEOUT = 120  # s: torch, PyBullet and viser import on a shared 2-core machine
THROTTLE_MS = 250  # ms between two clicks: viser's page drops a message within 50 ms of another
GOAL_ATOL = 1e-6  # m: a shifted goal arrives as sent
FAR, SHIFTED, OUTSIDE = "0.35 -0.3 0.45", "0.45 0.25 0.35", "1.5 0 0.3"

# Collected in the page: (Date.now() ms, the shown state's stamp in s) at each status change.
TIMING_JS = """() => {
  window.__rsds = [];
  let last = null;
  new MutationObserver(() => {
    const el = document.getElementById('rsds-status');
    const stamp = el && el.dataset.stamp;
    if (stamp && stamp !== last) { last = stamp; window.__rsds.push([Date.now(), +stamp]); }
  }).observe(document.body, {subtree: true, childList: true, attributes: true,
                             characterData: true});
}"""


def _start_dashboard(processes, port: int):
    proc = processes.start("dashboard", "--port", str(port), name="dashboard")
    wait_until(lambda: f":{port} " in proc.log_path.read_text() or proc.poll() is not None,
               START_TIMEOUT, 0.2, "the dashboard's address line")
    assert proc.poll() is None, proc.log_path.read_text()[-3000:]
    return proc


def _cpu_seconds(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / 100.0  # utime + stime, clock ticks of 10 ms


def _status(page) -> dict:
    return page.eval_on_selector("#rsds-status", "el => ({...el.dataset, text: el.innerText})")


def _wait_status(page, predicate, timeout: float, what: str) -> dict:
    return wait_until(lambda: (lambda s: s if predicate(s) else None)(_status(page)), timeout,
                      0.1, what)


def _watch(predicate, timeout: float) -> threading.Thread:
    """A thread polling ``predicate`` every 5 ms until true (``.seen``) or ``timeout`` s: a
    push lasts 0.2 s, shorter than a browser action may take to return on a loaded machine."""
    def run():
        deadline = time.monotonic() + timeout
        while not thread.seen and time.monotonic() < deadline:
            thread.seen = bool(predicate())
            time.sleep(0.005)

    thread = threading.Thread(target=run, daemon=True)
    thread.seen = False
    thread.start()
    return thread


def _xyz(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def _goal_at(feed, text: str):
    """The newest feedback whose goal is at ``text``'s position, or None."""
    return next((fb for fb in reversed(feed.feedbacks())
                 if np.allclose(fb["goal"].position, _xyz(text), atol=GOAL_ATOL)), None)


def _click(page, *labels: str) -> None:
    """Click the buttons, in order, without Playwright's wait for animation frames (which a
    starved software renderer makes seconds apart)."""
    for i, label in enumerate(labels):
        if i:  # viser's page sends at most one control message per 50 ms, the newest
            page.wait_for_timeout(THROTTLE_MS)
        page.get_by_role("button", name=label, exact=True).dispatch_event("click")


def _fill_goal(page, text: str) -> None:
    # viser's label has no input of its own: the field is the one in the label's row
    field = page.locator("xpath=//label[text()='Goal xyz (m)']/ancestor::div[.//input][1]//input")
    field.fill(text)
    field.blur()  # a click dispatched while the field still has the focus can be lost


def _move_goal(page, text: str) -> str:
    _fill_goal(page, text)
    before = page.inner_text("#rsds-notice")
    page.get_by_role("button", name="Move goal").click()
    return wait_until(lambda: (lambda n: n if n != before else None)(
        page.inner_text("#rsds-notice")), 10, 0.05, f"the page's answer to goal {text}")


def _timing(samples: list) -> dict:
    shown = np.array(samples, dtype=float)
    latency_ms = shown[:, 0] - shown[:, 1] * 1e3
    span_s = (shown[-1, 0] - shown[0, 0]) / 1e3
    return {"updates": len(shown), "frames_per_s": (len(shown) - 1) / span_s,
            "latency_ms_p50": float(np.median(latency_ms)),
            "latency_ms_p95": float(np.percentile(latency_ms, 95))}


def _execute_converges(page, dashboard) -> dict:
    """Execute from the page; the page's own status says it converged. Returns the page's
    timing and the dashboard's CPU share over the run, and writes the screenshot."""
    page.evaluate(TIMING_JS)
    cpu0, wall0 = _cpu_seconds(dashboard.pid), time.monotonic()
    page.get_by_role("button", name="Execute").click()
    done = _wait_status(page, lambda s: s["status"] == "succeeded", 60, "convergence")
    cpu = (_cpu_seconds(dashboard.pid) - cpu0) / (time.monotonic() - wall0)
    timing = _timing(page.evaluate("window.__rsds"))
    assert float(done["positionError"]) < 0.01, done
    page.wait_for_timeout(1500)  # the field arrows and the plot of the end
    close = page.locator("button.mantine-Notification-closeButton")  # "software WebGL"
    for i in range(close.count()):
        close.nth(i).click()
    page.screenshot(path=str(OUT / "dashboard.png"))
    return {"page": timing, "dashboard_cpu_fraction_of_one_core": cpu}


def _goal_shifts_and_refusals(page, feed) -> None:
    # with no run, a goal outside the workspace is refused with the reason (checked as the
    # simulator checks it)
    notice = _move_goal(page, OUTSIDE)
    assert "refused" in notice and "beyond the reach" in notice, notice

    # a goal changed from the page shifts the running execution (seen from the client).
    # The field is filled before Execute and both buttons are clicked at once: on a loaded
    # machine a browser action can take seconds, and the run lasts a few.
    assert "goal set" in _move_goal(page, FAR)
    _fill_goal(page, SHIFTED)
    _click(page, "Execute", "Move goal")
    shifted = feed.wait(lambda f: _goal_at(f, SHIFTED), 20, "the shifted goal in feedback")
    _wait_status(page, lambda s: s["goalId"] == shifted["goal_id"]
                 and s["status"] == "succeeded", 60, "the shifted run's convergence")
    assert "shifted" in page.inner_text("#rsds-notices")

    # while a run goes, a goal outside the workspace is refused by the simulator with the
    # reason shown, and the execution keeps its goal
    assert "goal set" in _move_goal(page, FAR)
    _fill_goal(page, OUTSIDE)
    _click(page, "Execute", "Move goal")
    refusal = wait_until(lambda: next((line for line in page.inner_text(
        "#rsds-notices").splitlines() if "keeps its goal" in line), None), 20, 0.1,
        "the refusal of the running shift")
    assert "beyond the reach" in refusal, refusal
    run = _wait_status(page, lambda s: s["status"] == "succeeded"
                       and s["goalId"] != shifted["goal_id"], 60, "the run's convergence")
    assert np.allclose(feed.feedback(run["goalId"])["goal"].position, _xyz(FAR))


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_the_page_shows_and_steers_the_cell(processes, zenoh_env):
    from playwright.sync_api import sync_playwright

    from clients import SkillClient
    from clients.telemetry import RobotFeed

    assert shutil.which(CHROMIUM), "install Debian's chromium: apt-get install -y chromium"
    processes.start("serve", "skill-server", name="skill_server")
    sim = processes.start("serve", "sim", name="sim")
    port = free_port()
    dashboard = _start_dashboard(processes, port)
    OUT.mkdir(parents=True, exist_ok=True)
    with SkillClient(timeout=5.0) as client, RobotFeed(client) as feed, sync_playwright() as pw:
        client.wait_for("skill_server", "sim", timeout=START_TIMEOUT)
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"http://127.0.0.1:{port}")
        page.wait_for_selector("#rsds-status", timeout=60_000)

        # the page loads and lists the shipped skills
        wait_until(lambda: all(s in page.inner_text("#rsds-skills") for s in ("geodesic", "grasp")),
                   30, 0.2, "the shipped skills in the page")
        _wait_status(page, lambda s: "sim up" in s["text"] and s["stamp"], 30, "sim state shown")
        figures = _execute_converges(page, dashboard)
        _goal_shifts_and_refusals(page, feed)

        # a push from the page is applied (seen in the simulator's state)
        pushed = _watch(lambda: (feed.state() or {}).get("wrench_active"), 30)
        _click(page, "Push")
        pushed.join()
        assert pushed.seen, "the push never showed in the simulator's state"

        # the simulator dies and comes back: the page says so and goes on
        processes.stop(sim)
        _wait_status(page, lambda s: "sim GONE" in s["text"], 20, "the simulator shown gone")
        processes.start("serve", "sim", name="sim")
        _wait_status(page, lambda s: "sim up" in s["text"] and "no state" not in s["text"],
                     START_TIMEOUT, "the simulator shown back")
        browser.close()
    (OUT / "timing.json").write_text(json.dumps(figures, indent=2))
    print(json.dumps(figures))
    # The targets (30 frames/s, 100 ms) are measured, not asserted (docs/dashboard.md): a
    # loaded 2-core machine starves the browser. These bounds catch a page that stopped.
    assert figures["page"]["frames_per_s"] > 5, figures
    assert figures["page"]["latency_ms_p50"] < 1000, figures
