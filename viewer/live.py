"""Live sessions in the viewer (``trunkplan view SCENE --live QUERY``; README, "Live mode").

:class:`LiveRun` runs a ``mode: live`` query with :class:`trunkplan.service.live.LiveSession` (the
same engine, streamer and result document as ``trunkplan live``) in a background thread against
the controller that ``connect`` opens — the command line passes the embedded simulated controller,
started at the query's start posture for each run, or ``--controller URL`` — and animates the
viewer at :data:`FRAME_HZ`: the trunk in its *measured* posture (coloured by the viewer's own
check, with the obstacles where they are) and the moving obstacles at their true positions. The
GUI's "Live" folder shows the engine's status as it runs (decision, predicted clearance, replans)
and the result when the run ends; "run live" starts another run.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

#: Frames a second the viewer shows of a running session [Hz].
FRAME_HZ = 15.0


class LiveRun:
    """One live query shown in a :class:`~trunkplan.viewer.viewer.Viewer`.

    viewer : Viewer — started
    query : planner.scene.Query — mode ``live``
    connect : callable returning a context manager that yields an *unopened* controller at the
        query's start posture (one per run)
    speed : overrides every scripted obstacle's speed [m/s]
    time_limit : [s], default the query's
    browser_starts : the page has a *run live* button. False for a controller that may be hardware
        (``view --controller``): anyone who can open the page could press it, and commanding
        hardware needs the operator's own command (its runs are only shown)
    """

    def __init__(self, viewer, query, connect: Callable, *, speed: float | None = None,
                 time_limit: float | None = None, browser_starts: bool = True) -> None:
        if query.mode != "live":
            raise ValueError(f"query {query.name!r}: expected mode live, got {query.mode}")
        self.viewer, self.query, self.connect = viewer, query, connect
        self.speed, self.time_limit = speed, time_limit
        self.result: dict | None = None  # the last run's result document
        self.status: dict = {}
        self.frames = 0  # frames shown during runs
        self.error: str | None = None
        self._thread: threading.Thread | None = None
        self._session = None
        self._controller = None
        self._done = threading.Event()  # the session ended (the frames stop)
        self._done.set()
        self._finished = threading.Event()  # ... and its last frame and result are shown (wait())
        self._finished.set()
        self.browser_starts = browser_starts
        self._button = None
        self._build_gui()

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        gui = self.viewer.server.gui
        with gui.add_folder("Live"):
            self._info = gui.add_markdown(f"`{self.query.name}`: not started.")
            if self.browser_starts:
                self._button = gui.add_button("run live")
                self._button.on_click(lambda _e: self.start())
            else:
                gui.add_markdown("This controller may be hardware: runs start from the command line "
                                 "(`trunkplan view --live --controller …`), never from this page.")

    def _set_info(self, text: str) -> None:
        if self.viewer.server is not None:
            self._info.content = text

    # ------------------------------------------------------------------ running

    @property
    def running(self) -> bool:
        """A run is under way, or its end is being shown (a new one starts after that)."""
        return not (self._done.is_set() and self._finished.is_set())

    def start(self) -> bool:
        """Start a run (False when one is running)."""
        if self.running:
            return False
        self._done.clear()
        self._finished.clear()
        self.result, self.error, self.status = None, None, {}
        if self._button is not None:
            self._button.disabled = True
        self._thread = threading.Thread(target=self._run, name="trunkplan-view-live", daemon=True)
        self._thread.start()
        threading.Thread(target=self._animate, name="trunkplan-view-live-frames", daemon=True).start()
        return True

    def wait(self, timeout: float | None = None) -> dict | None:
        """Wait for the run to end and its result to be shown; its result document (None when it
        did not end in time). The viewer may be stopped after it (it drew on a stopped server)."""
        self._finished.wait(timeout)
        return self.result

    def stop(self) -> None:
        """Stop a running session (it ends STOPPED)."""
        session = self._session
        if session is not None:
            session.stop()

    def _run(self) -> None:
        from trunkplan.hardware.errors import ControllerError
        from trunkplan.service.live import LiveSession

        v = self.viewer
        try:
            self._set_info(f"`{self.query.name}`: starting …")
            with self.connect() as ctl:
                session = LiveSession(v.scene, self.query, ctl, speed=self.speed, time_limit=self.time_limit)
                ctl.open()
                with ctl:
                    self._session, self._controller = session, ctl
                    self.result = session.run(on_status=self._on_status)
        except (ControllerError, OSError, ValueError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            self._set_info(f"`{self.query.name}`: could not run: {exc}")
        finally:
            self._session, self._controller = None, None
            self._done.set()
        try:
            if self.result is not None:
                self._show_last()
                self._set_info(self._result_text(self.result))
        finally:
            self._finished.set()
            if v.server is not None and self._button is not None:  # a new run only after this one's end is shown
                self._button.disabled = False

    def _on_status(self, status: dict) -> None:
        self.status = status
        c = status.get("predicted_clearance")
        clear = "-" if c is None else f"{c * 1e3:.0f} mm"
        self._set_info(f"`{self.query.name}` **{status['state']}** · t {status['t']:.1f} s · "
                       f"{status['replans']} replans · {status['decision']} · predicted clearance {clear}\n\n"
                       f"_{status['detail']}_")

    def _animate(self) -> None:
        period = 1.0 / FRAME_HZ
        while not self._done.wait(period):
            session, ctl = self._session, self._controller
            if session is None or ctl is None:
                continue
            fb = ctl.latest_feedback()
            if fb is None:
                continue
            self._frame(np.asarray(fb.sections, dtype=float), session.obstacles())

    def _frame(self, sections: np.ndarray, obstacles: dict) -> None:
        v = self.viewer
        with v._lock:  # (the viewer's drawing lock) not drawn on a server that stops meanwhile
            if v.server is None or v._stop.is_set():
                return
            for name, p in obstacles.items():
                v.move_obstacle(name, p)
            v.show(sections, sync=True)
        self.frames += 1

    def _show_last(self) -> None:
        """Show the last logged posture and obstacle positions (what the run ended with)."""
        log = self.result.get("log") or []
        if log:
            row = log[-1]
            self._frame(np.array([[x["s"], x["kappa"], x["phi"]] for x in row["sections"]]), row["obstacles"])

    @staticmethod
    def _result_text(doc: dict) -> str:
        def mm(x):
            return "-" if x is None else f"{x * 1e3:.1f} mm"

        def ms(x):
            return "-" if x is None else f"{x * 1e3:.1f} ms"

        text = f"**{doc['status']}**: {doc['detail']}"
        if "replans" in doc:
            text += (f"\n\n{doc['replans']} replans in {doc['duration']:.2f} s ({doc['replan_rate_hz']:.1f} Hz), "
                     f"reaction latency p99 {ms(doc['reaction_latency_p99'])}\n\n"
                     f"min clearance {mm(doc['min_clearance'])}, max tip error {mm(doc['max_tip_error'])} "
                     f"(tolerance {mm(doc['tolerance'])})")
        return text

