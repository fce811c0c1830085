"""Camera-mode keypoints: the person's colour markers found in an RGB-D frame with OpenCV.

Each marker of `shared.workcell.markers.MARKER_RGBA` is a flat-coloured sphere (body markers
`MARKER_RADIUS`, face markers `FACE_MARKER_RADIUS`). Per colour: `cv2.inRange` threshold and the
largest connected blob. The sphere centre starts on the ray through the blob centroid at the range
that each blob pixel's depth implies (exact ray-sphere geometry, median), and is refined by a
known-radius sphere fit to the blob's 3-D points, so a marker half hidden by its own hand or limb
is still measured at its centre. A marker whose blob covers less than `min_visible_frac` of its
projected disc, or whose fit is poor (`max_fit_rms_m`), is occluded: its keypoint is invalid,
never guessed. Camera points go to the world with `world_from_camera` (OpenCV convention).

The head pose is the rigid fit (Kabsch) of the three face markers to the face model. With the
nose and one cheek only (the other cheek turned away from the camera), the pose without head roll
that maps both is used (`head_no_roll_fallback`); with fewer, the head is invalid. No Zenoh here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.perception.features import Keypoints
from services.perception.config import CameraKeypointConfig
from shared.workcell import markers
from shared.workcell.markers import MARKER_RADIUS, MARKER_RGBA
from shared.contract.messages import CameraFrame

_EPS3 = 1e-9 * np.eye(3)
FACE_MARKERS = ("nose", "cheek_left", "cheek_right")
BODY_MARKERS = ("palm", "elbow", "shoulder")

#: the face model (shared/workcell/markers.py: the simulated person's face; for a real person a per-person
#: calibration passed to `MarkerKeypointDetector`) and the face markers' radii
FACE_MODEL: dict[str, np.ndarray] = {name: np.array(pos) for name, pos in markers.FACE_MODEL.items()}
FACE_MARKER_RADIUS: dict[str, float] = {n: markers.FACE_MARKER_RADIUS for n in FACE_MODEL}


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

    def head_pose(self, hits: dict[str, MarkerHit | None],
                  camera_pos: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """(head position, head rotation matrix) from the face markers, or None.

        Three markers: their rigid fit. Two (the nose and one cheek; the other cheek turned away):
        the pose without head roll that maps both (`config.head_no_roll_fallback`), choosing, of
        the two such poses, the one that faces the camera and turns the missing cheek away from it.
        """
        seen = [n for n in FACE_MARKERS if hits.get(n) is not None]
        if len(seen) == 3:
            observed = np.stack([hits[n].world for n in FACE_MARKERS])  # type: ignore[union-attr]
            r, t = rigid_fit(self.face_model, observed)
            return t, r
        if len(seen) == 2 and "nose" in seen and self.config.head_no_roll_fallback and camera_pos is not None:
            return self._head_pose_no_roll(hits, seen, camera_pos)
        return None

    def _head_pose_no_roll(self, hits, seen, camera_pos) -> tuple[np.ndarray, np.ndarray] | None:
        idx = [FACE_MARKERS.index(n) for n in seen]
        m_a, m_b = self.face_model[idx[0]], self.face_model[idx[1]]
        o_a, o_b = hits[seen[0]].world, hits[seen[1]].world
        v_m, v_o = m_b - m_a, o_b - o_a
        if abs(np.linalg.norm(v_o) - np.linalg.norm(v_m)) > 0.01:
            return None  # the two points do not fit the face model
        d = v_o / np.linalg.norm(v_o)
        a, b, c = v_m[2], -v_m[0], np.linalg.norm(v_m) * d[2]
        rho = math.hypot(a, b)
        if rho < 1e-9 or abs(c) > rho * 1.02:
            return None
        alpha, beta = math.atan2(b, a), math.acos(float(np.clip(c / rho, -1.0, 1.0)))
        missing = [n for n in FACE_MARKERS if n not in seen][0]
        m_miss = self.face_model[FACE_MARKERS.index(missing)]
        best, best_score = None, -np.inf
        for phi in (alpha + beta, alpha - beta):
            ry = np.array([[math.cos(phi), 0, math.sin(phi)], [0, 1, 0], [-math.sin(phi), 0, math.cos(phi)]])
            w = ry @ v_m
            if math.hypot(w[0], w[1]) < 1e-9:
                continue
            psi = math.atan2(d[1], d[0]) - math.atan2(w[1], w[0])
            rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
            r = rz @ ry
            t = 0.5 * ((o_a - r @ m_a) + (o_b - r @ m_b))
            to_cam = camera_pos - t
            to_cam /= np.linalg.norm(to_cam)
            facing = float(r[:, 0] @ to_cam)
            if facing <= 0.0:
                continue  # the face would point away from the camera that sees it
            # the visible markers should face the camera more than the missing one does
            vis = min(float((r @ self.face_model[i]) @ to_cam) for i in idx)
            score = vis - float((r @ m_miss) @ to_cam)
            if score > best_score:
                best, best_score = (t, r), score
        return best

    def detect(self, frame: CameraFrame) -> Keypoints:
        hits = self.find_markers(frame)
        pose = self.head_pose(hits, frame.world_from_camera[:3, 3])
        kp = Keypoints(t=frame.t, frame=frame.frame, extra={"hits": hits})
        kp.palm, kp.elbow, kp.shoulder = (None if hits[n] is None else hits[n].world for n in BODY_MARKERS)
        if pose is not None:
            kp.head_pos, rot = pose
            kp.head_normal = rot[:, 0]
        return kp
