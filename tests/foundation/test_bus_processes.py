"""Two processes exchange messages through the bus; malformed input is dropped, counted and survived."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from shared.runtime.bus import Bus, BusError
from shared.contract.codec import packb
from shared.contract.messages import Heartbeat, HumanSkeleton, Reply, StatusRequest

from tests.conftest import ROOT, service_env, stop_process, wait_reply

COUNTER = Path(__file__).with_name("skeleton_counter.py")


def skeleton(t: float) -> HumanSkeleton:
    return HumanSkeleton(t=t, palm=np.array([0.6, 0.0, 0.1]), elbow=np.zeros(3), shoulder=np.zeros(3),
                         head_pos=np.array([1.2, 0.0, 0.5]), head_quat=np.array([0.0, 0.0, 0.0, 1.0]))


@pytest.fixture
def counter_process(router_endpoint):
    proc = subprocess.Popen([sys.executable, str(COUNTER)], cwd=ROOT, env=service_env(router_endpoint),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        yield proc
    finally:
        stop_process(proc)


def wait_status(bus: Bus, service: str, timeout: float = 15.0) -> Reply:
    return wait_reply(bus, bus.keys.status(service), timeout)


def test_messages_cross_between_processes_and_bad_ones_are_dropped_and_counted(settings, counter_process):
    with Bus(settings, "test") as bus:
        wait_status(bus, "skeleton_counter")
        pub = bus.publisher(bus.keys.skeleton)
        pub.put(skeleton(1.0))
        bus.session.put(bus.keys.skeleton, b"\x93\x01\xc1garbage")  # malformed msgpack
        wrong_version = skeleton(2.0).to_dict()
        wrong_version["v"] = 2
        bus.session.put(bus.keys.skeleton, packb(wrong_version))
        bus.session.put(bus.keys.skeleton, packb({"v": 1, "t": 3.0}))  # missing fields
        pub.put(skeleton(4.0))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            status = wait_status(bus, "skeleton_counter")
            if len(status.data["received_t"]) >= 2:
                break
            time.sleep(0.1)
    assert status.ok
    assert status.data["received_t"] == [1.0, 4.0]
    assert status.data["counters"]["received"] == 5
    assert status.data["counters"]["dropped"] == 3


def test_a_service_heartbeats_with_its_counters(settings, counter_process):
    with Bus(settings, "test") as bus:
        beat = bus.subscribe_latest(bus.keys.heartbeat("skeleton_counter"), Heartbeat)
        hb = beat.wait(15.0)
        assert hb is not None and hb.service == "skeleton_counter" and hb.seq >= 0
        assert "skeleton_counter" in bus.alive_services()


def test_a_malformed_request_gets_an_error_reply_and_the_service_keeps_answering(settings, counter_process):
    with Bus(settings, "test") as bus:
        wait_status(bus, "skeleton_counter")
        replies = list(bus.session.get(bus.keys.status("skeleton_counter"), payload=b"\xc1", timeout=2.0))
        reply = Reply.decode(replies[0].ok.payload.to_bytes())
        assert not reply.ok and "malformed" in reply.error
        assert wait_status(bus, "skeleton_counter").ok


def test_sigterm_stops_a_service_within_two_seconds(settings, counter_process):
    with Bus(settings, "test") as bus:
        wait_status(bus, "skeleton_counter")
    start = time.monotonic()
    counter_process.send_signal(signal.SIGTERM)
    counter_process.wait(timeout=5)
    assert time.monotonic() - start < 2.0
    assert counter_process.returncode == 0
    assert b'"msg": "stopped"' in counter_process.stderr.read()


def test_a_request_without_a_queryable_fails_fast_with_a_clear_error(settings):
    with Bus(settings, "test") as bus:
        with pytest.raises(BusError, match="no queryable"):
            bus.request(bus.keys.status("nobody"), StatusRequest(t=0.0), timeout=1.0)
