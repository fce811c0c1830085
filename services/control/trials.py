"""Trial orchestration (no Zenoh): reset the sim, set the planner's mode, run the placements.

`TrialRunner.run` drives one trial through a `Workcell` port (the Zenoh implementation is in
service.py; the in-process one, on the lockstep harness, is studies/workcell.py `InProcessWorkcell`). Everything the workcell reports
(trial events, detections, planner status, object truth, robot state, services going offline) is
handed to `TrialRunner.feed` from any thread; the runner turns it into one `PlacementLog` per
placement, computes the metrics and stores placement, metrics and events in one transaction.

As in the paper, the person starts each placement only when the robot is back at its ready pose.
A placement fails (and with it the trial) when the robot is stopped by request, a critical service
goes offline or stops sending heartbeats (frozen, unreachable), the router goes offline, the
simulator's clock goes back (it restarted), or it does not finish within ``placement_timeout_s`` of
sim time. The reason names what failed. A stalled planner is the exception (`PlannerStall`): while
it is silent the simulator's watchdog brings the arm to rest, and a planner that comes back within
``planner_grace_s`` re-plans from the measured state, so the placement waits for it and goes on.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from services.control.metrics import PlacementLog, placement_metrics, timeout_reason
from services.control.placement_inputs import record_input, service_failure, stale_reason
from services.control.store import Store
from shared.runtime.config import GridConfig
from shared.contract.messages import RobotState

log = logging.getLogger("handover.control.trials")



class PlannerStall:
    """A planner gone quiet mid-placement, waited out for ``grace_s`` of wall time.

    It begins with the planner's heartbeat going stale (control's check, 2 s) or with the simulator's
    watchdog stopping the arm for want of planner messages (1 s of sim time), whichever comes first;
    the arm is brought to rest by the watchdog meanwhile. It ends when the planner's heartbeat is
    fresh again and, after a watchdog stop, the planner has sent a new trajectory (planned from the
    measured state: services/planner/reconcile.py). `failure` gives the reason once the stall has
    lasted longer than ``grace_s``: the one it began with, so a frozen planner is still named."""

    SERVICE = "planner"

    def __init__(self, grace_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.grace_s = grace_s
        self.clock = clock
        self.since: float | None = None  # wall time the stall began (None: no stall)
        self.reason = ""
        self.stale_age: float | None = None  # heartbeat age when it went stale (None: fresh)
        self.stopped_t: float | None = None  # sim time of a watchdog stop no new trajectory followed

    def absorb(self, kind: str, msg: Any, failure: str | None) -> str | None:
        """Track one input; returns ``failure`` unless it is the stall's own (waited out instead)."""
        if kind == "stale" and msg[0] == self.SERVICE:
            self.stale_age = float(msg[1])
            self._begin(failure)
            failure = None
        elif kind == "fresh" and msg == self.SERVICE:
            self.stale_age = None
        elif kind == "event" and msg.event == "robot_stopped" and (msg.data or {}).get("cause") == "watchdog":
            self.stopped_t = msg.t
            self._begin(failure)
            failure = None
        elif kind == "trajectory" and self.stopped_t is not None and msg.t > self.stopped_t:
            self.stopped_t = None
        if self.since is not None and self.stale_age is None and self.stopped_t is None:
            log.info("the planner is back after %.1f s: the placement goes on", self.clock() - self.since)
            self.since = None
        return failure

    def _begin(self, reason: str | None) -> None:
        if self.since is None:
            self.since, self.reason = self.clock(), reason or ""
            log.warning("%s: waiting up to %.0f s for the planner to come back", self.reason, self.grace_s)

    def failure(self) -> str | None:
        """Why the placement fails now (None: no stall, or still within the grace period)."""
        if self.since is None:
            return None
        waited = self.clock() - self.since
        if waited <= self.grace_s:
            return None
        if self.stale_age is not None:
            return stale_reason(self.SERVICE, self.stale_age + waited)
        return f"{self.reason}; the planner did not re-plan within {self.grace_s:g} s"


@dataclass
class TrialSpec:
    mode: str
    slots: list[tuple[int, int]]
    participant_seed: int = 0
    style: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    sim_rate: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "slots": [list(s) for s in self.slots], "participant_seed": self.participant_seed,
                "style": self.style, "seed": self.seed, "sim_rate": self.sim_rate}


def random_slots(grid: GridConfig, count: int, seed: int) -> list[tuple[int, int]]:
    """``count`` random cells of the grid, like the paper's 11 random slots."""
    rng = np.random.default_rng(seed)
    return [(int(rng.integers(grid.n)), int(rng.integers(grid.m))) for _ in range(count)]


class Workcell(Protocol):
    """What the runner needs from the rest of the system."""

    def reset(self, seed: int, rate: float, participant_seed: int = 0, style: dict | None = None) -> None: ...
    def set_mode(self, mode: str) -> None: ...
    def start_placement(self, cell: tuple[int, int], participant_seed: int, style: dict, seed: int,
                        placement_id: int) -> dict[str, Any]: ...
    def stop(self, reason: str) -> None: ...
    def robot_state(self) -> RobotState | None: ...
    def safety_record(self) -> dict[str, Any]: ...


class TrialFailed(Exception):
    pass


class TrialAborted(Exception):
    pass


class TrialRunner:
    def __init__(self, workcell: Workcell, store: Store, grid: GridConfig, placement_timeout_s: float = 60.0,
                 ready_timeout_s: float = 60.0, settle_s: float = 1.5, planner_grace_s: float = 10.0) -> None:
        self.settle_s = settle_s
        self.planner_grace_s = planner_grace_s
        self.workcell, self.store, self.grid = workcell, store, grid
        self.placement_timeout_s = placement_timeout_s
        self.ready_timeout_s = ready_timeout_s
        self._inbox: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=10_000)
        self._abort = threading.Event()
        self._interrupted = False
        self.current_trial: int | None = None
        self.current_placement: int | None = None
        self._stall = PlannerStall(planner_grace_s)

    # ---- inputs (any thread) ------------------------------------------------------------------
    def feed(self, kind: str, msg: Any) -> None:
        """Hand over one input: kind is "event", "detection", "planner", "trajectory", "objects", "lost"
        (a service name), "stale" (a service name and its heartbeat age) or "fresh" (a service name:
        its heartbeat is back after "stale")."""
        if self.current_trial is None:
            return
        try:
            self._inbox.put_nowait((kind, msg))
        except queue.Full:
            log.warning("trial inbox full: dropped a %s", kind)

    def abort(self, interrupted: bool = False) -> None:
        """Stop the running trial: ``aborted`` by a user, or ``interrupted`` when the service stops."""
        self._interrupted = interrupted
        self._abort.set()

    # ---- the trial ----------------------------------------------------------------------------
    def run(self, trial_id: int, spec: TrialSpec) -> str:
        """Run a stored trial to its end; returns the final status (done, failed, aborted)."""
        self.current_trial = trial_id
        self._stall = PlannerStall(self.planner_grace_s)  # a stall goes on across placements
        self._abort.clear()
        self._drain()
        try:
            self.store.set_status(trial_id, "running")
            # mode first: a planner leaving a predictive action may move the arm; the reset then puts
            # it back at ready and clears the planner's action state (sim_reset event)
            self.workcell.set_mode(spec.mode)
            self.workcell.reset(seed=spec.seed, rate=spec.sim_rate, participant_seed=spec.participant_seed,
                                style=spec.style)
            self._settle(self.settle_s)
            for idx, slot in enumerate(spec.slots):
                self.current_placement = idx
                self._run_placement(trial_id, idx, slot, spec)
            self.store.set_status(trial_id, "done")
            return "done"
        except TrialAborted:
            self._safe_stop("trial aborted")
            if self._interrupted:
                self.store.set_status(trial_id, "interrupted", "the control service stopped while the trial ran")
                return "interrupted"
            self.store.set_status(trial_id, "aborted", "aborted by request")
            return "aborted"
        except TrialFailed as exc:
            self._safe_stop(f"trial failed: {exc}")
            self.store.set_status(trial_id, "failed", str(exc))
            return "failed"
        except Exception as exc:
            log.exception("trial %s crashed", trial_id)
            self._safe_stop("trial crashed")
            self.store.set_status(trial_id, "failed", f"{type(exc).__name__}: {exc}")
            return "failed"
        finally:
            self.current_trial = None
            self.current_placement = None

    def _safe_stop(self, reason: str) -> None:
        try:
            self.workcell.stop(reason)
        except Exception as exc:
            log.warning("could not stop the robot (%s): %s", reason, exc)

    def _drain(self) -> None:
        while True:
            try:
                kind, msg = self._inbox.get_nowait()
            except queue.Empty:
                return
            self._stall.absorb(kind, msg, None)  # a stall's end is not lost with the rest

    def _sim_time(self) -> float | None:
        state = self.workcell.robot_state()
        return state.t if state is not None else None

    def _settle(self, seconds: float) -> None:
        """Let ``seconds`` of sim time pass (the participant sits still, every filter settles)."""
        start = self._sim_time()
        deadline = time.monotonic() + 30.0 + seconds * 10
        while time.monotonic() < deadline:
            if self._abort.is_set():
                raise TrialAborted()
            now = self._sim_time()
            if start is None:
                start = now
            elif now is not None and (now - start >= seconds or now < start):
                return
            time.sleep(0.02)
        raise TrialFailed("sim time does not advance")

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            if self._abort.is_set():
                raise TrialAborted()
            self._check_lost()
            state = self.workcell.robot_state()
            if state is not None and state.at_ready and not state.holding:
                return
            time.sleep(0.02)
        raise TrialFailed("the robot did not reach its ready pose")

    def _check_lost(self) -> None:
        try:
            while True:
                kind, msg = self._inbox.get_nowait()
                reason = self._stall.absorb(kind, msg, service_failure(kind, msg))
                if reason is not None:
                    raise TrialFailed(reason)
        except queue.Empty:
            pass
        reason = self._stall.failure()
        if reason is not None:
            raise TrialFailed(reason)

    def _run_placement(self, trial_id: int, idx: int, slot: tuple[int, int], spec: TrialSpec) -> None:
        self._wait_ready()
        plog = PlacementLog(slot=slot)
        self._drain()
        plan = self.workcell.start_placement(slot, spec.participant_seed, spec.style,
                                             seed=spec.seed * 1000 + idx, placement_id=idx)
        if plan.get("cube_pos") is not None:
            plog.true_pos = tuple(float(v) for v in plan["cube_pos"])
        started = self._sim_time() or 0.0
        wall_deadline = time.monotonic() + self.placement_timeout_s / max(spec.sim_rate, 1e-3) + 30.0
        failure: str | None = None
        while failure is None:
            if self._abort.is_set():
                self._store(trial_id, idx, slot, plog, "failed", "aborted")
                raise TrialAborted()
            try:
                kind, msg = self._inbox.get(timeout=0.05)
            except queue.Empty:
                kind, msg = None, None
            if kind is not None:
                failure = self._dispatch(plog, kind, msg, idx)
            failure = failure or self._stall.failure()
            if plog.t_returned is not None and plog.t_grasp is not None:
                break
            now = self._sim_time()
            if now is not None and now < started - 1e-6:
                failure = f"robot_sim restarted: sim time went back from {started:.3f} to {now:.3f} s"
            elif now is not None and now - started > self.placement_timeout_s:
                failure = timeout_reason(plog, idx, self.placement_timeout_s)
                self._whole_safety_record(plog)
            elif time.monotonic() > wall_deadline:
                failure = f"placement {idx} did not finish in time (wall clock)"
        if failure is not None:
            self._store(trial_id, idx, slot, plog, "failed", failure)
            raise TrialFailed(failure)
        self._store(trial_id, idx, slot, plog, "done", None)

    def _whole_safety_record(self, plog: PlacementLog) -> None:
        """The simulator's safety record of a placement that timed out, as it is now: the events carry
        it only up to the last one of them (often the person's placement_done, before the arm's
        approach). Left as the events had it when the simulator does not answer."""
        try:
            plog.safety = {**plog.safety, **self.workcell.safety_record()}
        except TrialFailed as exc:
            log.warning("timed-out placement: no safety record from the simulator (%s)", exc)

    def _store(self, trial_id: int, idx: int, slot: tuple[int, int], plog: PlacementLog, status: str,
               reason: str | None) -> None:
        self.store.add_placement(trial_id, idx, slot, status, placement_metrics(plog, self.grid), plog.events, reason)

    def _dispatch(self, plog: PlacementLog, kind: str, msg: Any, idx: int) -> str | None:
        """Record one input; returns a failure reason when it ends the placement (a planner stall
        does not, within its grace period)."""
        return self._stall.absorb(kind, msg, record_input(plog, kind, msg, idx, self.grid, self._sim_time))
