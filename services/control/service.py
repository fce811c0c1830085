"""The control service: the FastAPI app served by uvicorn, wired to the bus.

The bus is opened by the service runtime (shared/runtime/service.py) before the HTTP server starts and
closed after it stops, so the process always exits (a zenoh-python session left open with a
callback declared hangs the interpreter at exit). Zenoh callbacks only hand messages to
the trial runner's inbox; blocking requests run on the HTTP worker or trial threads.
"""
from __future__ import annotations

import threading
import time
from typing import Any

import uvicorn

from services.control.app import create_app
from services.control.live import LiveView, live_router
from services.control.store import Store
from services.control.trials import TrialFailed, TrialRunner
from shared.runtime.bus import Bus, BusError, Latest
from shared.contract.registry import CRITICAL_SERVICES
from shared.runtime.health import HealthMonitor
from shared.contract.messages import (Heatmap, HumanKeypoints, ModeRequest, ObjectDetection, ObjectTruth, PlacementRequest,
                            PlannerStatus, ResetRequest, RobotState, StatusRequest, StopRequest, Trajectory,
                            TrialEvent)
from shared.runtime.service import Service


class ZenohWorkcell:
    """The trial runner's view of the system, over Zenoh requests."""

    def __init__(self, bus: Bus, request_timeout_s: float = 5.0) -> None:
        self.bus = bus
        self.timeout = request_timeout_s
        self.state: Latest[RobotState] = bus.subscribe_latest(bus.keys.robot_state, RobotState)

    def _request(self, key: str, req: Any) -> dict[str, Any]:
        try:
            reply = self.bus.request(key, req, timeout=self.timeout)
        except BusError as exc:
            raise TrialFailed(str(exc)) from exc
        if not reply.ok:
            raise TrialFailed(f"{key.rsplit('/', 1)[-1]} refused: {reply.error}")
        return reply.data

    def _now(self) -> float:
        state = self.state.get()
        return state.t if state is not None else 0.0

    def reset(self, seed: int, rate: float, participant_seed: int = 0, style: dict | None = None) -> None:
        self._request(self.bus.keys.sim_reset, ResetRequest(t=self._now(), seed=seed, rate=rate,
                                                            participant_seed=participant_seed, style=style or {}))

    def set_mode(self, mode: str) -> None:
        self._request(self.bus.keys.planner_mode, ModeRequest(t=self._now(), mode=mode))

    def start_placement(self, cell, participant_seed, style, seed, placement_id) -> dict[str, Any]:
        return self._request(self.bus.keys.sim_placement, PlacementRequest(
            t=self._now(), cell=list(cell), participant_seed=participant_seed, style=style, seed=seed,
            placement_id=placement_id))

    def stop(self, reason: str) -> None:
        self._request(self.bus.keys.sim_stop, StopRequest(t=self._now(), reason=reason))

    def robot_state(self) -> RobotState | None:
        return self.state.get()

    def safety_record(self) -> dict[str, Any]:
        """robot_sim's safety record of the running placement (its status reply's)."""
        return dict(self._request(self.bus.keys.sim_state, StatusRequest(t=self._now()))["safety"]["record"])


class ControlService(Service):
    name = "control"

    def start(self, bus: Bus) -> None:
        self.store = Store(self.settings.control.db)
        if self.store.recovered:
            self.log.warning("marked %d trial(s) interrupted by the previous run", self.store.recovered)
        self.workcell = ZenohWorkcell(bus)
        self.runner = TrialRunner(self.workcell, self.store, self.settings.grid,
                                  planner_grace_s=self.settings.control.planner_grace_s)
        feed = self.runner.feed
        bus.subscribe(self.keys.trial_events, TrialEvent, lambda m: feed("event", m))
        bus.subscribe(self.keys.object_detection, ObjectDetection, lambda m: feed("detection", m))
        bus.subscribe(self.keys.planner_status, PlannerStatus, lambda m: feed("planner", m))
        bus.subscribe(self.keys.trajectory, Trajectory, lambda m: feed("trajectory", m))
        bus.subscribe(self.keys.objects, ObjectTruth, lambda m: feed("objects", m))
        self.health = HealthMonitor(bus, on_lost=self._on_lost)
        self._router_lost = False
        self._stale: set[str] = set()
        self._last_check = self._awake_since = time.monotonic()
        app = self.app = create_app(self.settings, self.store, self.runner, self.health.snapshot)
        cfg = self.settings.control
        self.live = self._live_view(bus)
        app.include_router(live_router(self.live, cfg.live_hz))
        # log_config=None: uvicorn's loggers go through the service's JSON handler like every other
        self.server = uvicorn.Server(uvicorn.Config(app, host=cfg.host, port=cfg.port, log_level="warning",
                                                    access_log=False, lifespan="off", log_config=None))
        self.server_thread = threading.Thread(target=self.server.run, name="http", daemon=True)
        self.server_thread.start()
        self.log.info("HTTP API on http://%s:%d", cfg.host, cfg.port)

    def _live_view(self, bus: Bus) -> LiveView:
        """The live page's state (services/control/live.py), fed by its own subscriptions."""
        live = LiveView(self.settings.grid, self.store, lambda: self.runner.current_trial,
                        token_required=bool(self.settings.control.token()))
        bus.subscribe(self.keys.heatmap, Heatmap, live.on_heatmap)
        bus.subscribe(self.keys.keypoints, HumanKeypoints, live.on_keypoints)
        bus.subscribe(self.keys.robot_state, RobotState, live.on_robot_state)
        bus.subscribe(self.keys.planner_status, PlannerStatus, live.on_planner)
        bus.subscribe(self.keys.object_detection, ObjectDetection, live.on_detection)
        bus.subscribe(self.keys.objects, ObjectTruth, live.on_objects)
        bus.subscribe(self.keys.trial_events, TrialEvent, live.on_event)
        return live

    def _on_lost(self, name: str) -> None:
        # a lost router takes every token with it: look again shortly and blame the router if it is gone
        timer = threading.Timer(0.3, self._report_lost, args=(name,))
        timer.daemon = True
        timer.start()

    def _router_up(self) -> bool | None:
        """Whether this session reaches a router (None: the session is closing)."""
        try:
            return bool(list(self.bus.session.info.routers_zid())) if self.bus is not None else True
        except Exception:
            return None

    def _report_lost(self, name: str) -> None:
        router_up = self._router_up()
        if router_up is None:
            return
        if not router_up:
            if not self._router_lost:
                self._router_lost = True
                self.log.warning("the Zenoh router is unreachable (lost %s with it)", name)
                self.runner.feed("lost", "router")
            return
        self._router_lost = False
        self.runner.feed("lost", name)

    def _check_heartbeats(self) -> None:
        """A critical service whose token is still there but whose heartbeat stopped (frozen, or its
        link to the router stalled) is reported to the trial runner once per such episode ("stale":
        it fails the trial, the planner after its grace period), and again when its heartbeat is
        back ("fresh"). Ages count only
        from when this loop last ran on time: after control itself was frozen, every heartbeat
        looks old until the ones queued meanwhile arrive."""
        limit = self.settings.rates.heartbeat_timeout_s
        now = time.monotonic()
        if now - self._last_check > 0.5 * limit:  # we were frozen or starved ourselves: look again later
            self._awake_since = now
        self._last_check = now
        awake = now - self._awake_since
        for name, h in self.health.snapshot().items():
            age = h["heartbeat_age_s"]
            if name in CRITICAL_SERVICES and h["alive"] and age is not None and min(age, awake) > limit:
                if name not in self._stale:
                    self._stale.add(name)
                    self.log.warning("%s sent no heartbeat for %.1f s", name, age)
                    self.runner.feed("stale", (name, age))
            elif name in self._stale:
                self._stale.discard(name)
                if h["alive"]:
                    self.log.info("%s sends heartbeats again", name)
                    self.runner.feed("fresh", name)

    def run(self, stop: threading.Event) -> None:
        while not stop.wait(0.2):
            if not self.server_thread.is_alive():
                raise RuntimeError("the HTTP server stopped")
            if self._router_lost and self._router_up():  # back: a next loss is reported again
                self._router_lost = False
            self._check_heartbeats()

    def shutdown(self) -> None:
        if hasattr(self, "runner") and self.runner.current_trial is not None:
            trial = self.runner.current_trial
            self.runner.abort(interrupted=True)
            for _ in range(30):  # let the trial thread stop the robot and mark the trial (<= 1.5 s)
                if self.runner.current_trial != trial:
                    break
                threading.Event().wait(0.05)
        if hasattr(self, "app"):
            self.app.state.studies.shutdown()  # a running study and its worker processes stop
        if hasattr(self, "live"):
            self.live.stopping.set()  # open live-view streams end, so the HTTP server can stop
        if hasattr(self, "server"):
            self.server.should_exit = True
            self.server_thread.join(timeout=1.5)
        if hasattr(self, "store"):
            self.store.close()

    def status(self) -> dict[str, Any]:
        runner = getattr(self, "runner", None)
        return {"trial": runner.current_trial if runner else None,
                "placement": runner.current_placement if runner else None}
