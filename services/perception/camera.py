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

_EPS3 = 1e-9 * np.eye(3)
FACE_MARKERS = ("nose", "cheek_left", "cheek_right")
BODY_MARKERS = ("palm", "elbow", "shoulder")

#: the face model: head-frame positions (x forward = head normal, y to the person's left, z up, origin
#: at the head centre) and radii of the face markers. These are the simulated person's
#: (services/robot_sim builds the same geometry; tests/perception checks they agree); for a real
#: person they are a per-person calibration passed to `MarkerKeypointDetector`.
HEAD_RADIUS = 0.09
FACE_MODEL: dict[str, np.ndarray] = {
    "nose": np.array([HEAD_RADIUS, 0.0, 0.0]),
    "cheek_left": np.array([0.6 * HEAD_RADIUS, 0.75 * HEAD_RADIUS, -0.02]),
    "cheek_right": np.array([0.6 * HEAD_RADIUS, -0.75 * HEAD_RADIUS, -0.02]),
}
FACE_MARKER_RADIUS: dict[str, float] = {n: 0.8 * MARKER_RADIUS for n in FACE_MODEL}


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
                 radius: float = MARKER_RADIUS, radii: dict[str, float] | None = None) -> None:
        self.config = config
        self.radius = radius
        self.radii = dict(FACE_MARKER_RADIUS if radii is None else radii)
        face_model = face_model or FACE_MODEL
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
        bx, by, bw, bh = cv2.boundingRect(mask)  # label only the region that has the colour at all
        if bw == 0 or bh == 0:
            return None
        n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask[by:by + bh, bx:bx + bw],
                                                                       connectivity=8)
        if n < 2:
            return None
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        area = int(stats[best, cv2.CC_STAT_AREA])
        x0, y0 = stats[best, cv2.CC_STAT_LEFT], stats[best, cv2.CC_STAT_TOP]
        w, h = stats[best, cv2.CC_STAT_WIDTH], stats[best, cv2.CC_STAT_HEIGHT]
        sub = labels[y0:y0 + h, x0:x0 + w] == best
        vs, us = np.nonzero(sub)
        us, vs = us + x0 + bx, vs + y0 + by
        z = frame.depth[vs, us].astype(float)
        ok = np.isfinite(z) & (z > 0) & (z < self.config.max_depth_m)
        if ok.sum() < 3:
            return None
        us, vs, z = us[ok], vs[ok], z[ok]
        k = frame.K
        fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
        u_c, v_c = centroids[best] + (bx, by)
        # every pixel's surface point and its angle to the centroid ray
        rays = np.stack([(us - cx) / fx, (vs - cy) / fy, np.ones_like(z)], axis=1)
        pts = rays * z[:, None]
        ell = np.sqrt(np.einsum("ij,ij->i", pts, pts))
        d_c = np.array([(u_c - cx) / fx, (v_c - cy) / fy, 1.0])
        d_c /= np.linalg.norm(d_c)
        cos_t = np.clip((pts @ d_c) / ell, -1.0, 1.0)
        radius = self.radii.get(name, self.radius)
        disc = radius ** 2 - ell ** 2 * (1.0 - cos_t ** 2)
        good = disc >= 0.0
        if good.sum() < 3:
            return None
        lam = float(np.median(ell[good] * cos_t[good] + np.sqrt(disc[good])))  # centre range
        centre = self._refine(pts, lam * d_c, radius)
        if centre is None:
            return None
        dist = float(np.linalg.norm(centre))
        r_px = fx * radius / max(np.sqrt(max(dist ** 2 - radius ** 2, 1e-12)), 1e-6)
        visible = area / (np.pi * r_px ** 2)
        if visible < self.config.min_visible_frac:
            return None  # mostly hidden: too little of it to measure
        world = frame.world_from_camera[:3, :3] @ centre + frame.world_from_camera[:3, 3]
        return MarkerHit(world=world, pixel=(float(u_c), float(v_c)), area=area, visible_frac=float(visible))

    def _refine(self, pts: np.ndarray, c: np.ndarray, radius: float) -> np.ndarray | None:
        """Known-radius sphere fit (Gauss-Newton on the inlier surface points), so a marker that is
        partly hidden (by its own limb, a hand) is still measured at its centre, not its visible part."""
        for _ in range(4):
            diff = pts - c
            dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
            res = dist - radius
            inl = np.abs(res) < max(0.25 * radius, 0.003)
            if inl.sum() < 4:
                return None
            jac = -diff[inl] / dist[inl, None]
            jtj = jac.T @ jac + _EPS3
            step = np.linalg.solve(jtj, -jac.T @ res[inl])
            c = c + step
            if np.linalg.norm(step) < 1e-5:
                break
        diff = pts - c
        res = np.sqrt(np.einsum("ij,ij->i", diff, diff)) - radius
        inl = np.abs(res) < max(0.25 * radius, 0.003)
        if inl.sum() < 4 or float(np.sqrt(np.mean(res[inl] ** 2))) > self.config.max_fit_rms_m:
            return None
        if float(c @ c) <= float(np.median(np.einsum("ij,ij->i", pts[inl], pts[inl]))):
            return None  # the centre must lie behind the seen surface
        return c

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
