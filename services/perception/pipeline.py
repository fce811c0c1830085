"""The perception core: messages in, `Features` and `ObjectDetection` out, no Zenoh.

`PerceptionCore` is what the service wraps and what lockstep batch studies call in-process:
`on_skeleton` (truth mode: sensing model, then features), `on_base_frame` (camera mode: marker
keypoints, then features) and `on_overhead_frame` (object detection; `on_objects` when
`detection.source = "truth"`). Every output is stamped with the `t` of the input it answers.
"""
from __future__ import annotations

import numpy as np

from services.perception.camera import MarkerKeypointDetector
from services.perception.detection import ObjectDetector
from services.perception.features import FeatureExtractor
from services.perception.sensing import SensingModel
from shared.runtime.config import Settings
from shared.contract.messages import CameraFrame, Features, HumanSkeleton, ObjectDetection, ObjectTruth


class PerceptionCore:
    def __init__(self, settings: Settings, face_model: dict[str, np.ndarray] | None = None) -> None:
        self.settings = settings
        cfg = settings.perception
        self.source = cfg.source
        self.features = FeatureExtractor.from_settings(settings)
        self.sensing = SensingModel(cfg.sensing)
        self.keypoints = MarkerKeypointDetector(cfg.keypoints, face_model)
        self.detector = ObjectDetector(cfg.detection, settings.grid)
        self.placement_id: int | None = None

    def reset(self, seed: int | None = None) -> None:
        self.features.reset()
        self.sensing.reset(seed)
        self.detector.reset()

    def set_placement(self, placement_id: int | None) -> None:
        """Tag camera-mode features with the placement the trial announced."""
        self.placement_id = placement_id

    def on_skeleton(self, sk: HumanSkeleton) -> Features | None:
        """Truth mode: the features available at sk.t, or None when the sensed frame is lost."""
        kp = self.sensing.step(sk)
        if kp is None:
            return None
        return self.features.step(kp, stamp=sk.t)

    def on_base_frame(self, frame: CameraFrame) -> Features:
        """Camera mode: the features of one robot-base RGB-D frame."""
        kp = self.keypoints.detect(frame, self.placement_id)
        return self.features.step(kp, stamp=frame.t)

    def on_overhead_frame(self, frame: CameraFrame) -> ObjectDetection:
        return self.detector.step(frame)

    def on_objects(self, objects: ObjectTruth) -> ObjectDetection:
        """Detection from the object truth (`perception.detection.source = "truth"`)."""
        return self.detector.step_truth(objects)

    def counters(self) -> dict[str, int]:
        return {**self.sensing.counters, **{f"object_{k}": v for k, v in self.detector.counters.items()}}
