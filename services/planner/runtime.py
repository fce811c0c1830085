"""The planner service's threading runtime (`PolicyThreads`): what turns the bus's callbacks into
the manager's steps."""
from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

import numpy as np

from services.planner.actions import Output
from services.planner.manager import ActionManager
from shared.contract.messages import Heatmap, ModeRequest, ObjectDetection, TrialEvent

log = logging.getLogger("handover.planner.runtime")


class PolicyThreads:
    """Algorithms 1 and 2 as two threads around one `ActionManager` (the service's runtime).

    The heatmap thread handles only the newest heatmap (older ones are counted as skipped); the
    detection thread handles detections in order and ticks the sequencing every ``tick_s`` of wall
    time with the newest robot state's sim time; while an action runs it re-publishes the status
    every ``planner.status_period_s`` (wall), which also keeps the simulator's watchdog fed. Planning
    happens outside the manager's lock, so one thread keeps deciding while the other plans; a result
    is committed only if no newer decision superseded it meanwhile (commit.py).
    """

    def __init__(self, manager: ActionManager, publish: Callable[[Output], None], tick_s: float = 0.02) -> None:
        self.manager = manager
        self.status_period_s = manager.cfg.status_period_s
        self._last_status = -np.inf
        self.publish = publish
        self.tick_s = tick_s
        self._heatmap: Heatmap | None = None
        self._heatmap_cv = threading.Condition()
        self._detections: queue.Queue[ObjectDetection | ModeRequest | TrialEvent] = queue.Queue(maxsize=100)
        self._stop = threading.Event()
        self.skipped_heatmaps = 0
        self._threads = [threading.Thread(target=self._predictive_loop, name="planner-predictive", daemon=True),
                         threading.Thread(target=self._definitive_loop, name="planner-definitive", daemon=True)]

    def start(self) -> None:
        for th in self._threads:
            th.start()

    def stop(self) -> None:
        self._stop.set()
        with self._heatmap_cv:
            self._heatmap_cv.notify_all()
        for th in self._threads:
            th.join(timeout=5.0)

    def put_heatmap(self, msg: Heatmap) -> None:
        with self._heatmap_cv:
            if self._heatmap is not None:
                self.skipped_heatmaps += 1
            self._heatmap = msg
            self._heatmap_cv.notify()

    def put_mode(self, msg: ModeRequest) -> None:
        """A mode switch, applied in order with the detections on the definitive thread."""
        self._detections.put(msg)

    def put_event(self, msg: TrialEvent) -> None:
        """A trial event the manager acts on (`ActionManager.EVENTS`), in order with the detections."""
        if msg.event in ActionManager.EVENTS:
            try:
                self._detections.put(msg, timeout=1.0)  # not to be lost: a reset must reach the manager
            except queue.Full:
                self.manager.count("events_dropped")

    def put_detection(self, msg: ObjectDetection) -> None:
        try:
            self._detections.put_nowait(msg)
        except queue.Full:
            self.manager.count("detections_dropped")

    def _emit(self, outs: list[Output]) -> None:
        for out in outs:
            try:
                self.publish(out)
            except Exception:
                log.exception("publishing a planner output failed")

    def _predictive_loop(self) -> None:
        while not self._stop.is_set():
            with self._heatmap_cv:
                while self._heatmap is None and not self._stop.is_set():
                    self._heatmap_cv.wait(0.5)
                msg, self._heatmap = self._heatmap, None
            if msg is None:
                continue
            try:
                self._emit(self.manager.on_heatmap(msg))
            except Exception:
                log.exception("predictive step failed")

    def _definitive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._detections.get(timeout=self.tick_s)
            except queue.Empty:
                msg = None
            try:
                if isinstance(msg, ModeRequest):
                    self._emit(self.manager.set_mode(msg.mode, msg.t))
                elif isinstance(msg, TrialEvent):
                    self._emit(self.manager.on_trial_event(msg))
                elif msg is not None:
                    self._emit(self.manager.on_detection(msg))
                robot = self.manager.robot
                if robot is not None:
                    outs = self.manager.tick(robot.t)
                    if not outs and time.monotonic() - self._last_status >= self.status_period_s:
                        outs = self.manager.keepalive(robot.t)
                    if outs:
                        self._last_status = time.monotonic()
                    self._emit(outs)
            except Exception:
                log.exception("definitive step failed")
