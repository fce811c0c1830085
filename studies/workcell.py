"""The control service's `Workcell` in one process: `TrialRunner` driving the lockstep harness.

`InProcessWorkcell` is the in-process implementation services/control/trials.py promises beside the
Zenoh one (services/control/service.py `ZenohWorkcell`). A thread steps a `Lockstep` harness (by
default the simulator without cameras and all four cores) in chunks of one robot-state period and
hands what the control service subscribes to to ``feed`` (normally `TrialRunner.feed`): trial
events (``"event"``), object detections (``"detection"``), planner statuses (``"planner"``) and the
object truth (``"objects"``). The runner's requests (reset, mode, placement, stop) are applied
between two steps under a lock, as robot_sim applies its queryables; sim time is paced at the
reset's ``rate`` times the wall clock (as fast as the machine allows when it cannot keep up). An
exception in a step stops the thread and reports robot_sim ``"lost"``: the trial fails at once, as
when the service dies.

    store = Store(path)
    with InProcessWorkcell(settings) as workcell:
        runner = TrialRunner(workcell, store, settings.grid)
        workcell.feed = runner.feed
        runner.run(store.create_trial(spec.mode, spec.to_dict()), spec)
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from services.control.trials import TrialFailed
from shared.contract.messages import RobotState
from shared.runtime.config import Settings
from studies.lockstep import Lockstep, StepRecord

log = logging.getLogger("handover.studies.workcell")


class InProcessWorkcell:
    def __init__(self, settings: Settings, harness: Lockstep | None = None,
                 feed: Callable[[str, Any], None] | None = None) -> None:
        """``harness``: default all four cores on a `Simulator` without cameras (perception must then
        read the object truth: ``perception.detection.source = "truth"``)."""
        if harness is None:
            from services.robot_sim.sim import Simulator

            harness = Lockstep(settings, Simulator(settings, cameras=False))
        self.harness = harness
        self.feed = feed
        self.rate = settings.sim.rate
        self.lock = threading.Lock()
        self._state: RobotState | None = harness.sim.robot_state()
        self._anchor = (time.monotonic(), harness.t)  # (wall, sim) time the pacing counts from
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="in-process-workcell", daemon=True)

    # ---- lifecycle --------------------------------------------------------------------------------
    def start(self) -> "InProcessWorkcell":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10.0)
        self.harness.close()

    def __enter__(self) -> "InProcessWorkcell":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ---- the Workcell protocol ----------------------------------------------------------------------
    def reset(self, seed: int, rate: float, participant_seed: int = 0, style: dict | None = None) -> None:
        with self.lock:
            try:
                self.harness.reset(seed, keep_time=True, participant_seed=participant_seed, style=style)
            except (TypeError, ValueError) as exc:
                raise TrialFailed(f"reset refused: bad participant style: {exc}") from exc
            if rate is not None:
                self.rate = float(rate)
            self._anchor = (time.monotonic(), self.harness.t)

    def set_mode(self, mode: str) -> None:
        with self.lock:
            self.harness.set_mode(mode)  # its outputs take effect, and are handed over, as the steps reach them

    def start_placement(self, cell, participant_seed, style, seed, placement_id) -> dict[str, Any]:
        with self.lock:
            sim = self.harness.sim
            try:
                plan = sim.start_placement(cell, participant_seed=participant_seed, seed=seed, style=style,
                                           placement_id=placement_id)
            except ValueError as exc:
                raise TrialFailed(f"placement refused: {exc}") from exc
            return {"placement_id": sim.placement_id, **plan.summary()}

    def stop(self, reason: str) -> None:
        with self.lock:
            self.harness.sim.stop(reason)

    def robot_state(self) -> RobotState | None:
        return self._state

    def safety_record(self) -> dict[str, Any]:
        with self.lock:
            return self.harness.sim.safety.record.summary()

    # ---- the stepping thread ----------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            wall0, sim0 = self._anchor
            ahead = (self.harness.t - sim0) / max(self.rate, 1e-6) - (time.monotonic() - wall0)
            if ahead > 0:
                self._stop.wait(min(ahead, 0.02))
                continue
            try:
                with self.lock:
                    rec = self.harness.step()
            except Exception:  # as if the simulator's process died: the runner fails the trial at once
                log.exception("the lockstep harness failed; the in-process workcell stops")
                if self.feed is not None:
                    self.feed("lost", "robot_sim")
                return
            if rec.sim.robot_states:
                self._state = rec.sim.robot_states[-1]
            self._hand_over_record(rec)

    def _hand_over_record(self, rec: StepRecord) -> None:
        """What the control service subscribes to; planner statuses of the outputs that took effect."""
        if self.feed is None:
            return
        for kind, msgs in (("event", rec.sim.events), ("detection", rec.detections), ("objects", rec.sim.objects),
                           ("planner", [o.status for o in rec.outputs]),
                           ("trajectory", [o.trajectory for o in rec.outputs if o.trajectory is not None])):
            for msg in msgs:
                self.feed(kind, msg)
