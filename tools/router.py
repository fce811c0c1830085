"""A loopback Zenoh router in a Python process (zenohd is not packaged for these machines).

`handover router` runs it; clients connect to ``zenoh.router`` (default tcp/127.0.0.1:7447).
For multi-host deployments use zenohd from the Zenoh project with deploy/zenoh/router.json5.
"""
from __future__ import annotations

import logging
import signal
import threading

from shared.runtime.bus import Bus
from shared.runtime.config import Settings
from shared.runtime.service import setup_logging


def run_router(settings: Settings, stop: threading.Event | None = None) -> int:
    setup_logging("router", settings.log_level)
    log = logging.getLogger("handover.router")
    stop = stop or threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    bus = Bus(settings, "router")
    try:
        bus.open(role="router")
        bus.declare_token(bus.keys.alive("router"))
        log.info("routing on %s", settings.zenoh.router)
        stop.wait()
        return 0
    except Exception:
        log.exception("router failed")
        return 1
    finally:
        bus.close()
        log.info("stopped")
