"""Camera-mode keypoints: the person's colour markers found in an RGB-D frame with OpenCV.

Each marker of `shared.markers.MARKER_RGBA` is a flat-coloured sphere of radius `MARKER_RADIUS`.
Per colour: `cv2.inRange` threshold, the largest connected blob, and a visibility test (the blob
must cover `min_visible_frac` of the disc that a sphere at its depth projects to, else the marker
is occluded and its keypoint is invalid - never guessed). The sphere centre lies on the ray through
the blob centroid; its range follows exactly from each blob pixel's depth (ray-sphere geometry) and
the median is taken. Camera points go to the world with `world_from_camera` (OpenCV convention).
The head pose is the rigid fit (Kabsch) of the three face markers to their head-frame positions.
No Zenoh here.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.perception.features import Keypoints
from shared.config import CameraKeypointConfig
from shared.markers import MARKER_RADIUS, MARKER_RGBA
from shared.schemas import CameraFrame

FACE_MARKERS = ("nose", "cheek_left", "cheek_right")
BODY_MARKERS = ("palm", "elbow", "shoulder")

#: head-frame positions (x forward = head normal, y to the person's left, z up) of the face markers
#: used when no other face model is given: nose ahead of the cheeks, all at one height.
DEFAULT_FACE_MODEL: dict[str, np.ndarray] = {
    "nose": np.array([0.10, 0.0, 0.0]),
    "cheek_left": np.array([0.06, 0.06, 0.0]),
    "cheek_right": np.array([0.06, -0.06, 0.0]),
}


@dataclass
class MarkerHit:
    """One marker found in a frame."""

    world: np.ndarray  # sphere centre, world frame, metres
    pixel: tuple[float, float]  # blob centroid (u, v)
    area: int  # blob pixels
    visible_frac: float  # area / area of the projected disc


def rigid_fit(model: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising |R model_i + t - observed_i| (Kabsch, no reflection)."""
    mc, oc = model.mean(axis=0), observed.mean(axis=0)
    h = (model - mc).T @ (observed - oc)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, oc - r @ mc


class MarkerKeypointDetector:
    """`detect(frame)` -> `Keypoints` in the world frame from one robot-base RGB-D frame."""

    def __init__(self, config: CameraKeypointConfig, face_model: dict[str, np.ndarray] | None = None,
                 radius: float = MARKER_RADIUS) -> None:
        self.config = config
        self.radius = radius
        face_model = face_model or DEFAULT_FACE_MODEL
        self.face_model = np.stack([np.asarray(face_model[n], dtype=float) for n in FACE_MARKERS])
        tol = config.color_tol
        self._ranges = {}
        for name, rgba in MARKER_RGBA.items():
            c = np.array([round(255 * x) for x in rgba[:3]], dtype=int)
            self._ranges[name] = (np.clip(c - tol, 0, 255).astype(np.uint8),
                                  np.clip(c + tol, 0, 255).astype(np.uint8))

    def find_markers(self, frame: CameraFrame) -> dict[str, MarkerHit | None]:
        return {name: self._find(frame, name) for name in self._ranges}

    def _find(self, frame: CameraFrame, name: str) -> MarkerHit | None:
        lo, hi = self._ranges[name]
        mask = cv2.inRange(frame.rgb, lo, hi)
        n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n < 2:
            return None
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        area = int(stats[best, cv2.CC_STAT_AREA])
        x0, y0 = stats[best, cv2.CC_STAT_LEFT], stats[best, cv2.CC_STAT_TOP]
        w, h = stats[best, cv2.CC_STAT_WIDTH], stats[best, cv2.CC_STAT_HEIGHT]
        sub = labels[y0:y0 + h, x0:x0 + w] == best
        vs, us = np.nonzero(sub)
        us, vs = us + x0, vs + y0
        z = frame.depth[vs, us].astype(float)
        ok = np.isfinite(z) & (z > 0) & (z < self.config.max_depth_m)
        if ok.sum() < 3:
            return None
        us, vs, z = us[ok], vs[ok], z[ok]
        k = frame.K
        fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
        u_c, v_c = centroids[best]
        # every pixel's surface point and its angle to the centroid ray
        rays = np.stack([(us - cx) / fx, (vs - cy) / fy, np.ones_like(z)], axis=1)
        pts = rays * z[:, None]
        ell = np.linalg.norm(pts, axis=1)
        d_c = np.array([(u_c - cx) / fx, (v_c - cy) / fy, 1.0])
        d_c /= np.linalg.norm(d_c)
        cos_t = np.clip((pts @ d_c) / ell, -1.0, 1.0)
        disc = self.radius ** 2 - ell ** 2 * (1.0 - cos_t ** 2)
        good = disc >= 0.0
        if good.sum() < 3:
            return None
        lam = float(np.median(ell[good] * cos_t[good] + np.sqrt(disc[good])))  # centre range
        centre = lam * d_c
        r_px = fx * self.radius / max(np.sqrt(max(lam ** 2 - self.radius ** 2, 1e-12)), 1e-6)
        visible = area / (np.pi * r_px ** 2)
        if visible < self.config.min_visible_frac:
            return None  # partly hidden: its centroid would be biased, so it is not measured
        world = frame.world_from_camera[:3, :3] @ centre + frame.world_from_camera[:3, 3]
        return MarkerHit(world=world, pixel=(float(u_c), float(v_c)), area=area, visible_frac=float(visible))

    def head_pose(self, hits: dict[str, MarkerHit | None]) -> tuple[np.ndarray, np.ndarray] | None:
        """(head position, head rotation matrix) from the three face markers, or None."""
        if any(hits.get(n) is None for n in FACE_MARKERS):
            return None
        observed = np.stack([hits[n].world for n in FACE_MARKERS])  # type: ignore[union-attr]
        r, t = rigid_fit(self.face_model, observed)
        return t, r

    def detect(self, frame: CameraFrame, placement_id: int | None = None) -> Keypoints:
        hits = self.find_markers(frame)
        pose = self.head_pose(hits)
        kp = Keypoints(t=frame.t, frame=frame.frame, placement_id=placement_id, extra={"hits": hits})
        kp.palm, kp.elbow, kp.shoulder = (None if hits[n] is None else hits[n].world for n in BODY_MARKERS)
        if pose is not None:
            kp.head_pos, rot = pose
            kp.head_normal = rot[:, 0]
        return kp
