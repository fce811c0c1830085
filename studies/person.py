"""The simulated person alone as a lockstep source: skeletons, no physics, no robot, no rendering.

`PersonSource` has the part of the `Simulator` interface the harness reads (``t``, ``step``
returning the simulator's `StepOutput` of the messages that fell due) and runs robot_sim's own
`Person` (services/robot_sim/person.py), so intent datasets and person-driven tests see the
skeleton stream the simulator would publish, at a fraction of the cost. Skeletons come at
``rates.skeleton_hz`` on whole multiples of the period (``t = k / hz``), the first one at or after
the start time.

    source = PersonSource(settings, participant_seed=7, t=9.5, placement_id=0)
    plan = source.start_placement((2, 3), seed=0, placement_id=1, at=10.0)  # planned now, announced at 10 s
    out = source.step(0.1)   # out.skeletons; events, robot_states, objects and frames stay empty
"""
from __future__ import annotations

import math
from typing import Any

from services.robot_sim.person import Person, PersonStyle, PlacementPlan
from services.robot_sim.sim import StepOutput
from services.robot_sim.world import layout_for
from shared.contract.messages import Clock
from shared.runtime.config import Settings


class PersonSource:
    """One participant at the table, stepped on sim time; `start_placement` plans their next reach."""

    cameras_on = False

    def __init__(self, settings: Settings, participant_seed: int = 0, style: dict[str, Any] | None = None,
                 t: float = 0.0, placement_id: int | None = None) -> None:
        person_style = PersonStyle.draw(participant_seed).with_overrides(style or {})
        self.person = Person(settings.grid, layout_for(settings), participant_seed, person_style)
        self.dt = 1.0 / settings.rates.skeleton_hz
        self._t = float(t)
        self._next_k = math.ceil(self._t / self.dt)
        self.placement_id = placement_id
        self._announce: tuple[float, int | None] | None = None  # (sim time, id) of the next placement
        self.plan: PlacementPlan | None = None

    @property
    def t(self) -> float:
        return self._t

    def start_placement(self, cell: tuple[int, int], seed: int = 0, placement_id: int | None = None,
                        at: float | None = None, force: dict[str, Any] | None = None) -> PlacementPlan:
        """Plan a placement requested at ``at`` (default now); skeletons from then on carry
        ``placement_id`` (default the previous id + 1)."""
        at = self._t if at is None else float(at)
        self.plan = self.person.plan(cell, at, seed, force=force)
        self._announce = (at, placement_id if placement_id is not None else (self.placement_id or 0) + 1)
        return self.plan

    def step(self, duration: float) -> StepOutput:
        """The skeletons due within the next ``duration`` of sim time (the simulator's step output)."""
        self._t += float(duration)
        k_end = math.floor(self._t / self.dt + 1e-9)
        out = StepOutput(t=self._t, clock=Clock(t=self._t, mode="lockstep"))
        side = self.person.style.side
        for k in range(self._next_k, k_end + 1):
            t = k * self.dt
            if self._announce is not None and t >= self._announce[0] - 1e-9:
                self.placement_id, self._announce = self._announce[1], None
            out.skeletons.append(self.person.pose(t).skeleton(t, side, self.placement_id))
        self._next_k = max(self._next_k, k_end + 1)
        return out
