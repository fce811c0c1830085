"""Whole simulated placements through the overhead camera: the cube detector against the simulator's truth.

One placement (`whole_placement`): the simulated person (services/robot_sim) picks up a cube, puts it
in a cell and goes back to rest; every overhead frame at 30 Hz goes through `ObjectDetector`, until
`hand_veto_s + 0.5` s after the hand is back at rest. `placement_problems` says what is wrong with
the detector's reports of one placement whose cube ends up visible in its aimed cell: never reported,
reported while the cube was in the hand, reported more than once or cleared again, before the release,
in the wrong cell, or more than 1 cm off. `cube_top_visible_frac` (segmentation: truth the detector
does not get) tells whether the person's resting hand covers the cube.

Used by the perception tests (tests/perception/test_simulated_placement.py: a handful of placements)
and the perception benchmark (bench/perception.py: 200 random ones). Needs services/robot_sim and
MuJoCo rendering: choose ``MUJOCO_GL`` before mujoco is imported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.perception.detection import ObjectDetector
from shared.contract.messages import ObjectDetection
from shared.runtime.config import GridConfig, Settings
from shared.workcell.markers import CUBE_SIZE

FPS = 30.0
MAX_ERROR_M = 0.01


@dataclass
class PlacementRun:
    cell: tuple[int, int]  # the cell the person aimed at
    plan: object  # services.robot_sim.person.PlacementPlan
    messages: list[tuple[ObjectDetection, bool]]  # every detector output, with "the cube was in the hand"
    truth: np.ndarray  # where the cube ended (its centre)

    @property
    def detections(self) -> list[tuple[ObjectDetection, bool]]:
        """The outputs that report a cube."""
        return [(m, held) for m, held in self.messages if m.detected]

    def count(self, event: str) -> int:
        return sum(m.event == event for m, _ in self.messages)

    @property
    def reported_in_hand(self) -> bool:
        return any(held for _, held in self.detections)

    @property
    def delay(self) -> float | None:
        """Sim seconds from the release to the first report."""
        d = self.detections
        return d[0][0].t - self.plan.t_release if d else None


def whole_placement(sim, cell: tuple[int, int], participant: int, seed: int,
                    settings: Settings | None = None) -> PlacementRun:
    """One whole placement in ``sim`` (a services.robot_sim Simulator), every overhead frame detected."""
    settings = settings or sim.settings
    cfg = settings.perception.detection
    sim.reset(0)
    plan = sim.start_placement(cell, participant_seed=participant, seed=seed)
    det = ObjectDetector(cfg, settings.grid)
    messages = []
    while sim.t < plan.t_done + cfg.hand_veto_s + 0.5:
        sim.step(1 / FPS, render=False)
        msg = det.step(sim.render("overhead"))
        messages.append((msg, bool(sim.objects().held_by_human[0])))
    return PlacementRun(tuple(cell), plan, messages, sim.objects().pos[0])


def cube_top_visible_frac(sim, grid: GridConfig) -> float:
    """Fraction of the cube's top face the overhead camera sees now (segmentation)."""
    import mujoco

    gid = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, f"{sim.objects().ids[0]}_geom")
    if gid < 0:
        raise LookupError(f"no geom {sim.objects().ids[0]}_geom in the simulator's model")
    frame = sim.render("overhead")
    seg = sim.renderer("overhead").segmentation(sim.data)[..., 0]
    h, w = frame.depth.shape
    vv, uu = np.mgrid[0:h, 0:w]
    k, pose = frame.K, frame.world_from_camera
    rays = np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1], np.ones((h, w))], axis=-1)
    z = pose[2, 3] + frame.depth * (rays @ pose[2, :3])
    top = (seg == gid) & (np.abs(z - (grid.table_z + CUBE_SIZE)) < 0.001)
    face_px = (k[0, 0] * CUBE_SIZE / (pose[2, 3] - grid.table_z - CUBE_SIZE)) ** 2
    return float(top.sum()) / face_px


def placement_problems(run: PlacementRun, grid: GridConfig) -> list[str]:
    """What is wrong with the reports of a placement whose cube is visible in its aimed cell (none: [])."""
    problems = []
    if run.reported_in_hand:
        first_held = next(m.t for m, held in run.detections if held)
        problems.append(f"reported while the cube was in the hand (t={first_held:.3f})")
    detections = run.detections
    if not detections:
        return problems + ["the cube was never reported after the release"]
    if run.count("detected") != 1:
        problems.append(f"detected {run.count('detected')} times, not once")
    if run.count("cleared"):
        problems.append(f"cleared {run.count('cleared')} times although the cube stayed")
    first = detections[0][0]
    if first.event != "detected":
        problems.append(f"the first report is a {first.event!r} event")
    if not first.t > run.plan.t_release:
        problems.append(f"reported at t={first.t:.3f}, before the release at {run.plan.t_release:.3f}")
    landed = grid.cell_of(*run.truth[:2])
    if first.cell != list(run.cell) or landed is None or first.cell != list(landed):
        problems.append(f"reported in cell {first.cell}, aimed at {list(run.cell)}, landed in {landed}")
    err = float(np.linalg.norm(first.pos - run.truth))
    if not err < MAX_ERROR_M:
        problems.append(f"reported {err * 1000:.1f} mm from the cube")
    return problems
