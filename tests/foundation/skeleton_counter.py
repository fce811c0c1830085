"""A tiny service run as a separate process by the bus tests: it records the skeletons it receives.

Run as ``python tests/foundation/skeleton_counter.py`` (it joins the router in HANDOVER_ZENOH__ROUTER).
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from shared.contract.messages import HumanSkeleton  # noqa: E402
from shared.runtime.service import Service, main_for  # noqa: E402


class SkeletonCounter(Service):
    name = "skeleton_counter"

    def start(self, bus):
        self.received: list[float] = []
        bus.subscribe(self.keys.skeleton, HumanSkeleton, lambda msg: self.received.append(msg.t))

    def status(self):
        return {"received_t": list(self.received)}


if __name__ == "__main__":
    main_for(SkeletonCounter)
