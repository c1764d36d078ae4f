"""The dashboard's side panel: status, controls, error plot, skills, training jobs, telemetry.

Only widgets and how things read; what the buttons do is `Dashboard`'s (app.py). Elements a
browser test looks for carry an ``id`` (``rsds-status``, ``rsds-notice``, ``rsds-skills``) and
the status's figures as ``data-*`` attributes.
"""

from __future__ import annotations

import collections
import html
import time

import numpy as np
import viser
import viser.uplot as uplot

PUSH_DIRECTIONS = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
                   "+z": (0, 0, 1), "-z": (0, 0, -1)}
DEFAULT_GOAL = (0.5, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0)  # m and (x, y, z, w): in front, hand down
NOTICES = 4  # answers to actions the page keeps showing
PLOT_POINTS = 400  # samples of the error plot (20 s of 20 Hz feedback)


def parse_position(text: str) -> np.ndarray:
    """``"x y z"`` (spaces or commas, metres) as (3,), or ValueError saying what is expected."""
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ValueError(f"goal {text!r}: expected three numbers in metres, e.g. 0.5 0.2 0.3")\
            from None
    if len(values) != 3 or not np.all(np.isfinite(values)):
        raise ValueError(f"goal {text!r}: expected three finite numbers in metres")
    return np.array(values)


class Panels:
    """The widgets of the side panel, shared by every open tab."""

    def __init__(self, server: viser.ViserServer):
        gui = server.gui
        gui.configure_theme(control_width="large", dark_mode=False)
        self.status = gui.add_html(_status_html({}))
        self.notice = gui.add_html(_notice_html([("", "ready", False)]))
        self._notices: collections.deque = collections.deque(maxlen=NOTICES)
        with gui.add_folder("Execute"):
            self.skill = gui.add_dropdown("Skill", ("(none yet)",))
            self.goal_text = gui.add_text("Goal xyz (m)", " ".join(f"{v:g}" for v in
                                                                  DEFAULT_GOAL[:3]))
            self.move_goal = gui.add_button("Move goal")
            self.execute = gui.add_button("Execute", color="green")
            self.cancel = gui.add_button("Cancel", color="red")
            self.reset = gui.add_button("Reset")
        with gui.add_folder("Push the hand"):
            self.push_direction = gui.add_dropdown("Direction", tuple(PUSH_DIRECTIONS),
                                                  initial_value="+y")
            self.push_force = gui.add_slider("Force (N)", min=0.0, max=100.0, step=1.0,
                                             initial_value=30.0)
            self.push = gui.add_button("Push")
        with gui.add_folder("Errors"):
            # two points to start with: the page keeps the x range relative to the data's, which
            # an empty first series leaves undefined
            t, zero = np.array([0.0, 0.1]), np.zeros(2)
            self.plot = gui.add_uplot(
                (t, zero, zero),
                (uplot.Series(label="t (s)"),
                 uplot.Series(label="position (mm)", stroke="#d9480f", width=2),
                 uplot.Series(label="orientation (deg)", stroke="#1c7ed6", width=2)),
                scales={"x": uplot.Scale(time=False, auto=True)}, aspect=1.8)
        with gui.add_folder("Skills"):
            self.skills = gui.add_html(_table_html("rsds-skills", [], ("skill", "version",
                                                                       "manifold", "trained")))
        with gui.add_folder("Training jobs"):
            self.jobs = gui.add_html(_table_html("rsds-jobs", [], ("job", "skill", "progress")))
        with gui.add_folder("Telemetry"):
            self.telemetry = gui.add_html("<pre id='rsds-telemetry'>waiting for frames</pre>")
        self.show_field = gui.add_checkbox("Show the learned field", True)

    def push_force_vector(self) -> np.ndarray:
        return np.asarray(PUSH_DIRECTIONS[self.push_direction.value], float) * \
            float(self.push_force.value)

    def set_status(self, figures: dict) -> None:
        content = _status_html(figures)
        if content != self.status.content:  # unchanged: nothing sent (40 times a second)
            self.status.content = content

    def set_notice(self, text: str, error: bool = False) -> None:
        """The answer to the newest action, above the older ones (NOTICES kept)."""
        self._notices.appendleft((time.strftime("%H:%M:%S"), text, error))
        self.notice.content = _notice_html(list(self._notices))

    def set_skills(self, rows: list[tuple]) -> None:
        self.skills.content = _table_html("rsds-skills", rows, ("skill", "version", "manifold",
                                                                "trained"))

    def set_jobs(self, rows: list[tuple]) -> None:
        self.jobs.content = _table_html("rsds-jobs", rows, ("job", "skill", "progress"))

    def set_telemetry(self, lines: list[str]) -> None:
        body = html.escape("\n".join(lines)) or "no telemetry"
        self.telemetry.content = f"<pre id='rsds-telemetry' style='font-size:10px'>{body}</pre>"

    def set_errors(self, t: np.ndarray, position_mm: np.ndarray, orientation_deg: np.ndarray):
        if len(t) >= 2:  # a run's first moments: keep the previous plot
            self.plot.data = (t, position_mm, orientation_deg)


def _status_html(f: dict) -> str:
    """The status block; ``f``: stamp (the shown state's Unix time), execution fields, the
    services' liveness line. Its data-* attributes are what a test or a script reads."""
    attrs = {"stamp": f.get("stamp", ""), "status": f.get("status", "idle"),
             "goal-id": f.get("goal_id", ""), "skill": f.get("skill", ""),
             "viewers": f.get("viewers", 0), "position-error": f.get("position_error", ""),
             "demos": f.get("demos", "")}
    data = " ".join(f'data-{k}="{html.escape(str(v))}"' for k, v in attrs.items())
    lines = [html.escape(line) for line in f.get("lines", ["waiting for the cell"])]
    return (f"<div id='rsds-status' {data} style='font-family:monospace;font-size:12px'>"
            + "<br>".join(lines) + "</div>")


def _notice_html(notices: list[tuple]) -> str:
    """The newest notice (``#rsds-notice``), then the older ones (``#rsds-notices``)."""
    def item(stamp: str, text: str, error: bool, element_id: str = "") -> str:
        color = "#c92a2a" if error else "#2b8a3e"
        return (f"<div {element_id} data-error='{int(error)}' style='color:{color}'>"
                f"{stamp} {html.escape(text)}</div>")

    first, older = notices[0], notices[1:]
    return (f"<div id='rsds-notices' style='font-size:12px'>{item(*first, 'id=rsds-notice')}"
            + "".join(item(*n) for n in older) + "</div>")


def _table_html(element_id: str, rows: list[tuple], head: tuple) -> str:
    cells = "".join(f"<th align='left'>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                   for row in rows) or f"<tr><td colspan='{len(head)}'>none</td></tr>"
    return (f"<table id='{element_id}' style='font-size:12px;width:100%'><tr>{cells}</tr>"
            f"{body}</table>")
