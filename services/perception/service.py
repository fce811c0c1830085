"""The perception service: a thin Zenoh wrapper around `PerceptionCore`.

Subscriptions only enqueue (Zenoh threads stay free); one worker thread processes the inputs in
arrival order and publishes `perception/features` and `perception/object`. Malformed payloads are
dropped and counted by the bus; a frame that decodes but fails in processing is counted in
``processing_errors`` and skipped.
"""
from __future__ import annotations

import queue
import threading
from typing import Any

from services.perception.pipeline import PerceptionCore
from shared.runtime.bus import Bus
from shared.contract.messages import CameraFrame, HumanSkeleton, Message, ObjectTruth, TrialEvent
from shared.runtime.service import Service


class PerceptionService(Service):
    name = "perception"

    def __init__(self, settings, face_model=None) -> None:
        super().__init__(settings)
        self.core = PerceptionCore(settings, face_model)
        self._inbox: queue.Queue[tuple[str, Message]] = queue.Queue(maxsize=64)
        self.last_detection: dict[str, Any] = {}

    def _enqueue(self, kind: str):
        def put(msg: Message) -> None:
            while True:
                try:
                    self._inbox.put_nowait((kind, msg))
                    return
                except queue.Full:
                    try:
                        self._inbox.get_nowait()
                        self.counters.inc("inbox_overflow")
                    except queue.Empty:
                        pass
        return put

    def start(self, bus: Bus) -> None:
        cfg = self.settings.perception
        self.pub_features = bus.publisher(self.keys.features)
        self.pub_object = bus.publisher(self.keys.object_detection)
        if cfg.source == "truth":
            bus.subscribe(self.keys.skeleton, HumanSkeleton, self._enqueue("skeleton"))
        else:
            bus.subscribe(self.keys.camera(cfg.keypoints.camera), CameraFrame, self._enqueue("base"))
            bus.subscribe(self.keys.trial_events, TrialEvent, self._on_event)
        if cfg.detection.source == "camera":
            bus.subscribe(self.keys.camera(cfg.detection.camera), CameraFrame, self._enqueue("overhead"))
        else:
            bus.subscribe(self.keys.objects, ObjectTruth, self._enqueue("objects"))

    def _on_event(self, ev: TrialEvent) -> None:
        if ev.event == "placement_start":
            self.core.set_placement(ev.placement_id)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                kind, msg = self._inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                self._process(kind, msg)
            except Exception:
                self.counters.inc("processing_errors")
                self.log.exception("processing a %s message failed; skipped", kind)

    def _process(self, kind: str, msg: Message) -> None:
        if kind == "skeleton":
            feats = self.core.on_skeleton(msg)  # type: ignore[arg-type]
            if feats is None:
                self.counters.inc("frames_lost")
                return
            self.pub_features.put(feats)
            self.counters.inc("features")
        elif kind == "base":
            self.pub_features.put(self.core.on_base_frame(msg))  # type: ignore[arg-type]
            self.counters.inc("features")
        else:
            det = (self.core.on_overhead_frame(msg) if kind == "overhead"  # type: ignore[arg-type]
                   else self.core.on_objects(msg))  # type: ignore[arg-type]
            self.pub_object.put(det)
            if det.event != "update":
                self.counters.inc(f"object_{det.event}")
                self.log.info("object %s at %s cell %s (t=%.3f)", det.event, det.pos.round(4).tolist(),
                              det.cell, det.t)
            self.last_detection = {"detected": det.detected, "cell": det.cell, "t": det.t}

    def status(self) -> dict[str, Any]:
        return {"source": self.settings.perception.source, "core": self.core.counters(),
                "object": self.last_detection, "inbox": self._inbox.qsize()}
