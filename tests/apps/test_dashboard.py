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
# A run after the first may end aborted on a loaded machine (the skill server's answers late:
# "velocity source silent"); what those checks are about is its goal, not its convergence.
ENDED = ("succeeded", "aborted")
# The runs that a goal change from the page must catch while they go are long (0.8-0.9 m, about
# 4 s) so that a starved browser's second click still finds them running (a run of 0.27 m,
# 2 s, once ended before the click arrived): ACROSS from where the drag leaves the robot
# (DRAGGED), FAR from SHIFTED.
ACROSS, SHIFTED, FAR, OUTSIDE = "0.4 0.35 0.5", "0.45 0.25 0.35", "0.3 -0.5 0.45", "1.5 0 0.3"
DRAGGED = "0.3 -0.55 0.35"  # 0.78 m from the first run's goal: a run of seconds to drag in
VIEWPORT = (1280, 800)  # px; the 3D canvas fills the page, the panel floats over it
# The dashboard's initial camera (apps/dashboard/scene.py) and viser's default field of view:
# where the test finds the goal's handle on the screen.
CAMERA, LOOK_AT, FOV_DEG = np.array([1.25, -1.05, 0.85]), np.array([0.3, 0.0, 0.3]), 75.0
HANDLE_GRIP = 0.12  # m along the handle's arrow (its scale 0.18: the shaft, past the frame's axes)
DRAG_PX = 40  # px dragged along the arrow

# Collected in the page: (Date.now() ms, the shown state's stamp in s) at each status change.
TIMING_JS = (REPO / "apps" / "dashboard" / "page_timing.js").read_text()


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
    field = _field(page, "Goal xyz (m)")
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


def _screen(p: np.ndarray) -> np.ndarray:
    """The page pixel (x, y) of world point ``p`` (m) seen by the initial camera (three.js
    perspective, +z up, vertical field of view)."""
    back = (CAMERA - LOOK_AT) / np.linalg.norm(CAMERA - LOOK_AT)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    d = p - CAMERA
    depth = -d @ back
    f = 1.0 / np.tan(np.radians(FOV_DEG) / 2)
    w, h = VIEWPORT
    ndc = np.array([f * (d @ right) / depth / (w / h), f * (d @ up) / depth])
    return np.array([(ndc[0] + 1) / 2 * w, (1 - ndc[1]) / 2 * h])


def _drag_goal(page, feed, goal_text: str) -> None:
    """Drag the goal handle's y arrow with the mouse while a run goes: the running execution's
    goal moves along the arrow (seen from the client), nothing else of it changes."""
    goal = np.array(_xyz(goal_text))
    # the goal's orientation (x, y, z, w) = (1, 0, 0, 0), a half turn about x: local y is -y
    arrow = np.array([0.0, -1.0, 0.0])
    grip, tip = _screen(goal + HANDLE_GRIP * arrow), _screen(goal + 0.18 * arrow)
    step = (tip - grip) / np.linalg.norm(tip - grip) * DRAG_PX / 4
    page.mouse.move(*grip)
    page.mouse.down()  # grabbed before the run starts: a browser action may take seconds
    _click(page, "Execute")
    started = feed.wait(lambda f: _goal_at(f, goal_text), 20, "the run toward the goal")
    # a starved page handles a pointer move every second or so, and the run lasts a few: the
    # first move is already a shift of centimetres
    page.mouse.move(*(grip + 2 * step))
    page.mouse.move(*(grip + 4 * step), steps=4)
    page.mouse.up()

    def moved(f):
        fb = f.feedback(started["goal_id"])
        return fb if fb and fb["goal"].position[1] < goal[1] - 0.005 else None

    fb = feed.wait(moved, 20, "the dragged goal in the run's feedback")
    end = np.asarray(fb["goal"].position)
    assert np.allclose(end[[0, 2]], goal[[0, 2]], atol=2e-3), end  # along the arrow only
    np.testing.assert_allclose(fb["goal"].orientation, started["goal"].orientation, atol=1e-6)
    _wait_status(page, lambda s: s["goalId"] == started["goal_id"] and s["status"] in ENDED,
                 60, "the dragged run's end")


def _field(page, label: str):
    """The input of a viser control: its label has no input of its own, the row has."""
    return page.locator(f"xpath=//label[text()='{label}']/ancestor::div[.//input][1]//input")


def _choose_skill(page, name: str) -> None:
    page.get_by_role("combobox", name="Skill").click()  # viser's dropdown: a Mantine select
    page.get_by_role("option", name=name, exact=True).click()


def _demonstrations_drawn(page, client, name: str) -> None:
    """Choose a shipped skill taught by demonstration: the page draws them (its status counts
    them), and a run of it converges; the README's screenshot is taken then."""
    _choose_skill(page, name)
    shown = _wait_status(page, lambda s: s["demos"].startswith(f"{name}:"), 20,
                         f"the demonstrations of {name} drawn")
    assert int(shown["demos"].split(":")[1]) >= 5, shown
    _move_goal(page, "0.5 0.2 0.3")
    # A skill's first single-state query loads its compiled kernels, which on a loaded machine
    # can outlast the simulator's 1 s silence limit: asked once before, as a server warms up.
    client.velocity(name, np.array([0.5, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]), timeout=60.0)
    _click(page, "Execute")
    _wait_status(page, lambda s: s["skill"] == name and s["status"] == "succeeded", 60,
                 f"the run of {name}")
    page.wait_for_timeout(1500)  # the field arrows and the plot of the end
    close = page.locator("button.mantine-Notification-closeButton")  # "software WebGL"
    for i in range(close.count()):
        close.nth(i).click()
    page.wait_for_timeout(800)  # its closing animation
    page.screenshot(path=str(OUT / "dashboard.png"))


def _second_tab(browser, page, port: int) -> None:
    """A second tab sees the same cell and shares the controls; the first says so and goes on."""
    other = browser.new_page(viewport={"width": 800, "height": 600})
    other.goto(f"http://127.0.0.1:{port}")
    other.wait_for_selector("#rsds-status", timeout=60_000)
    _wait_status(page, lambda s: s["viewers"] == "2", 30, "two viewers counted")
    assert "viewer connected (2 open)" in page.inner_text("#rsds-notices")
    _wait_status(other, lambda s: "sim up" in s["text"] and s["stamp"], 30, "the cell in tab 2")
    other.close()
    _wait_status(page, lambda s: s["viewers"] == "1", 30, "one viewer again")


def _execute_converges(page, dashboard) -> dict:
    """Execute from the page; the page's own status says it converged. Returns the page's
    timing and the dashboard's CPU share over the run."""
    page.evaluate(TIMING_JS)
    cpu0, wall0 = _cpu_seconds(dashboard.pid), time.monotonic()
    _click(page, "Execute")
    done = _wait_status(page, lambda s: s["status"] == "succeeded", 60, "convergence")
    cpu = (_cpu_seconds(dashboard.pid) - cpu0) / (time.monotonic() - wall0)
    timing = _timing(page.evaluate("window.__rsds"))
    assert float(done["positionError"]) < 0.01, done
    return {"page": timing, "dashboard_cpu_fraction_of_one_core": cpu}


def _goal_shifts_and_refusals(page, feed) -> None:
    # with no run, a goal outside the workspace is refused with the reason (checked as the
    # simulator checks it)
    notice = _move_goal(page, OUTSIDE)
    assert "refused" in notice and "beyond the reach" in notice, notice

    # a goal changed from the page shifts the running execution (seen from the client).
    # The field is filled before Execute and both buttons are clicked at once: on a loaded
    # machine a browser action can take seconds, and the run lasts a few.
    assert "goal set" in _move_goal(page, ACROSS)
    _fill_goal(page, SHIFTED)
    _click(page, "Execute", "Move goal")
    shifted = feed.wait(lambda f: _goal_at(f, SHIFTED), 20, "the shifted goal in feedback")
    _wait_status(page, lambda s: s["goalId"] == shifted["goal_id"]
                 and s["status"] in ENDED, 60, "the shifted run's end")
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
    run = _wait_status(page, lambda s: s["status"] in ENDED
                       and s["goalId"] != shifted["goal_id"], 60, "the run's end")
    assert np.allclose(feed.feedback(run["goalId"])["goal"].position, _xyz(FAR))


@pytest.mark.slow
@pytest.mark.timeout(600)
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
        page = browser.new_page(viewport={"width": VIEWPORT[0], "height": VIEWPORT[1]})
        page.goto(f"http://127.0.0.1:{port}")
        page.wait_for_selector("#rsds-status", timeout=60_000)

        # the page loads and lists the shipped skills
        wait_until(lambda: all(s in page.inner_text("#rsds-skills") for s in ("geodesic", "grasp")),
                   30, 0.2, "the shipped skills in the page")
        _wait_status(page, lambda s: "sim up" in s["text"] and s["stamp"], 30, "sim state shown")
        # a starved browser may take long to lay out the rest of the first page
        page.get_by_role("button", name="Execute", exact=True).wait_for(
            state="attached", timeout=START_TIMEOUT * 1000)
        figures = _execute_converges(page, dashboard)
        _move_goal(page, DRAGGED)
        _drag_goal(page, feed, DRAGGED)
        _goal_shifts_and_refusals(page, feed)

        # a push from the page is applied (seen in the simulator's state)
        pushed = _watch(lambda: (feed.state() or {}).get("wrench_active"), 30)
        _click(page, "Push")
        pushed.join()
        assert pushed.seen, "the push never showed in the simulator's state"
        _demonstrations_drawn(page, client, "grasp")
        _second_tab(browser, page, port)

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
    # loaded 2-core machine starves the browser (3 frames/s at load 15). These bounds catch a
    # page that stopped.
    assert figures["page"]["frames_per_s"] > 1, figures
    assert figures["page"]["latency_ms_p50"] < 1000, figures
