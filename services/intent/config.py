"""intent's settings section (`[intent]`), registered with the loader through the service registry
(shared/contract/registry.py)."""
from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, Field

class IntentConfig(BaseModel):
    checkpoint: Path | None = None
    history: int = Field(10, ge=1, description="h: number of maps in the weighted prediction")
    decay: float = Field(0.1, ge=0, lt=1, description="eps: weight decay per older map")
    gap_reset_s: float = Field(0.5, gt=0, description="reset the hidden state after a gap in features")
    rest_window_s: float = Field(1.0, gt=0, description="reset while the palm has rested this long ...")
    rest_radius_m: float = Field(0.10, gt=0, description="... within this distance of its mean position")
    rest_gate: bool = Field(True, description="while the palm rests (the same test over rest_gate_s, and its "
                                              "latest position still within the radius) no placement is under "
                                              "way: p_bar and p_hat are 0")
    rest_gate_s: float = Field(0.5, gt=0, description="the rest gate's window")
    rest_gate_radius_m: float = Field(0.07, gt=0, description="the rest gate's radius (as rest_radius_m, tighter)")
    posterior: bool = Field(False, description="publish the per-cell posterior's mass within the planner's "
                                               "tolerance of the argmax (Heatmap.p_within; an NNLS per map, "
                                               "about 0.1 ms): the planner's posterior trigger needs it")
