"""The planner's settings section (`[planner]`), registered with the loader through the service
registry (shared/contract/registry.py)."""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class PlannerConfig(BaseModel):
    mode: Literal["preemptive", "reactive"] = "preemptive"
    gamma: float = Field(0.3, ge=0, le=1, description="execution limit on p_hat for predictive actions")
    tol_x_cells: int = Field(1, ge=0)
    tol_y_cells: int = Field(2, ge=0)
    trigger: Literal["paper", "posterior"] = Field(
        "paper", description="paper: a predictive action once p_hat > gamma; posterior: and the per-cell "
                             "posterior puts posterior_target of its mass within tolerance of the cell "
                             "(Heatmap.p_within; needs intent.posterior)")
    posterior_target: float = Field(0.9, gt=0, le=1, description="the posterior trigger's probability that "
                                                                 "the cell is within tolerance")
    # motions (services/planner/README.md)
    traverse_height: float = Field(0.20, gt=0.05, le=0.6, description="TCP height above the table for traversals")
    # the traversal pose stops short of its cell, towards the robot, so that neither the gripper nor
    # the arm hides the cell from the overhead camera (x offset at the grid's near and far edge)
    traverse_offset_near: float = Field(-0.10, ge=-0.4, le=0.4, description="traversal x offset at the near edge, m")
    traverse_offset_far: float = Field(-0.20, ge=-0.4, le=0.4, description="traversal x offset at the far edge, m")
    pregrasp_clearance: float = Field(0.05, gt=0, le=0.3, description="TCP height above the cube top at pre-grasp")
    bin_pos: list[float] = Field(default_factory=lambda: [0.10, -0.60, 0.25],
                                 description="world TCP position where the cube is dropped into the bin")
    velocity_scale: float = Field(1.0, gt=0, le=1, description="fraction of the arm's joint velocity limits (both modes)")
    blend_stages: bool = Field(False, description="time consecutive motion stages as one motion through their goals "
                                                   "(no stop between them; the paper's motions are sequential)")
    gripper_preshape: bool = Field(True, description="open the gripper only to the cube's diagonal plus "
                                                     "preshape_clearance as it reaches the pre-grasp (services/planner/grasp.py)")
    preshape_clearance: float = Field(0.01, ge=0, le=0.03, description="m between each finger pad and the cube's corner, pre-shaped")
    close_on_arrival: bool = Field(True, description="send the close as the descent ends, so the pre-shaped pads "
                                                     "reach the cube as the arm comes to rest (services/planner/grasp.py)")
    grip_squeeze: float = Field(0.005, gt=0, le=0.02,
                                description="m the close goes past the cube's narrowest width before the lift (grip force)")
    grasp_close_s: float | None = Field(
        None, gt=0, description="dwell at the grasp pose while the gripper closes (default: the way the fingers close "
                                "at the Sawyer electric gripper's 0.3 m/s, shared.workcell.arm.GRIPPER_SPEED)")
    pick_retries: int = Field(2, ge=0, le=10, description="a pick that ended without the cube in the gripper "
                                                         "(a missed grasp) is planned again this often")
    drop_s: float = Field(0.3, gt=0, description="dwell over the bin while the gripper opens")
    start_latency_s: float = Field(0.10, ge=0, description="a new trajectory starts this long after its input's t")
    latency_charge: Literal["fixed", "wall"] = Field(
        "fixed", description="lockstep: charge start_latency_s, or the measured planning wall time if longer")
    # preemption hysteresis
    dwell_s: float = Field(0.3, ge=0, description="min sim time between two predictive trajectories")
    persist: int = Field(2, ge=1, description="heatmaps in a row a new predictive cell must win")
    retry_s: float = Field(0.1, gt=0, description="retry a blocked motion after this much sim time")
    predictive_abandon_s: float = Field(2.0, gt=0, description="back to ready after a prediction nothing came of")
    predictive_hold_s: float = Field(
        8.0, gt=0, description="back to ready after a prediction nothing came of while the perceived palm is down "
                               "on the predicted cell (the person still holding the cube there: intent's rest "
                               "gate quiets a still hand)")
    status_period_s: float = Field(0.2, gt=0, description="service: re-publish the status this often (wall) while moving")
    # reconciling with the measured state (services/planner/README.md)
    reconcile_grace_s: float = Field(
        0.3, gt=0, description="sim time after its start within which the sim must report our trajectory as running")
    reconcile_deviation: float = Field(
        0.45, gt=0, lt=0.5, description="rad: measured q this far from the planned q(t) means the sim is not on our plan")
    # collision model
    human_margin: float = Field(0.03, ge=0, description="safety margin around the person's arm and head, m")
    keypoint_hold_s: float = Field(
        0.5, ge=0, description="a keypoint perception did not measure keeps its last measurement this long, s")
    table_margin: float = Field(0.01, ge=0)
    cube_margin: float = Field(0.01, ge=0)
    # STOMP and the OMPL fallback
    stomp_waypoints: int = Field(32, ge=8, le=256)
    stomp_rollouts: int = Field(10, ge=2)
    stomp_iterations: int = Field(60, ge=1)
    stomp_budget_s: float = Field(0.25, gt=0, description="wall-time budget of one STOMP solve")
    ompl_time_s: float = Field(1.0, gt=0)
    ompl_resolution: float = Field(0.005, gt=0, le=0.05, description="validity check resolution, fraction of extent")
    ompl_process: bool = Field(True, description="run OMPL in a spawn worker process (it holds the GIL)")
    seed: int = 0
