"""The Zenoh key space: every key of the system is built here from the workcell name.

All keys live under ``handover/<workcell>/``; docs/keys.md is the table users read. No other module
spells a key literally.
"""
from __future__ import annotations

from dataclasses import dataclass

ROOT = "handover"

#: the key prefix of each service's own keys (robot_sim publishes under ``sim/``)
SERVICE_PREFIX = {
    "robot_sim": "sim",
    "perception": "perception",
    "intent": "intent",
    "planner": "planner",
    "control": "control",
    "router": "router",
}


@dataclass(frozen=True)
class Keys:
    """Every key of one workcell."""

    workcell: str = "wc0"

    def _k(self, *parts: str) -> str:
        for p in parts:
            if not p or p.startswith("@") or any(c in p for c in "*$?#"):
                raise ValueError(f"invalid key chunk {p!r}")
        return "/".join((ROOT, self.workcell, *parts))

    # ---- streams ----
    @property
    def all(self) -> str:
        return f"{ROOT}/{self.workcell}/**"

    @property
    def clock(self) -> str:
        return self._k("sim", "clock")

    @property
    def robot_state(self) -> str:
        return self._k("sim", "robot", "state")

    @property
    def skeleton(self) -> str:
        return self._k("sim", "human", "skeleton")

    def camera(self, name: str) -> str:
        return self._k("sim", "camera", name)

    @property
    def objects(self) -> str:
        return self._k("sim", "objects")

    @property
    def features(self) -> str:
        return self._k("perception", "features")

    @property
    def object_detection(self) -> str:
        return self._k("perception", "object")

    @property
    def heatmap(self) -> str:
        return self._k("intent", "heatmap")

    @property
    def trajectory(self) -> str:
        return self._k("planner", "trajectory")

    @property
    def planner_status(self) -> str:
        return self._k("planner", "status")

    @property
    def trial_events(self) -> str:
        return self._k("trial", "events")

    # ---- commands (queryables) ----
    def command(self, service: str, name: str) -> str:
        return self._k(SERVICE_PREFIX.get(service, service), "cmd", name)

    def status(self, service: str) -> str:
        return self.command(service, "status")

    @property
    def sim_reset(self) -> str:
        return self.command("robot_sim", "reset")

    @property
    def sim_placement(self) -> str:
        return self.command("robot_sim", "placement")

    @property
    def sim_state(self) -> str:
        return self.command("robot_sim", "state")

    @property
    def sim_stop(self) -> str:
        return self.command("robot_sim", "stop")

    @property
    def planner_mode(self) -> str:
        return self.command("planner", "mode")

    # ---- health ----
    def alive(self, service: str) -> str:
        return self._k("alive", service)

    @property
    def alive_all(self) -> str:
        return f"{ROOT}/{self.workcell}/alive/*"

    def heartbeat(self, service: str) -> str:
        return self._k("health", service)

    @property
    def heartbeat_all(self) -> str:
        return f"{ROOT}/{self.workcell}/health/*"

    # ---- benchmarks ----
    def bench(self, name: str) -> str:
        return self._k("bench", name)
