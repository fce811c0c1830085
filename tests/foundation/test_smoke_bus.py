"""The bus carries a typed message between two sessions through a real router."""
import time

import msgspec
import numpy as np

from shared.runtime.bus import Bus
from shared.contract.messages import HumanSkeleton


def test_a_published_skeleton_reaches_a_subscriber_through_the_router(settings):
    with Bus(settings, "a") as a, Bus(settings, "b") as b:
        got = b.subscribe_latest(b.keys.skeleton, HumanSkeleton)
        msg = HumanSkeleton(t=1.5, palm=np.ones(3), elbow=np.zeros(3), shoulder=np.zeros(3),
                            head_pos=np.zeros(3), head_quat=np.array([1.0, 0, 0, 0]))
        received, deadline = None, time.monotonic() + 5.0
        while received is None and time.monotonic() < deadline:  # until b's subscription is in place
            a.publish(a.keys.skeleton, msg)
            received = got.wait(0.05)
        assert received is not None and received.t == 1.5
        np.testing.assert_array_equal(received.palm, np.ones(3))


def test_a_channel_holds_valid_messages_in_order_until_drained_and_drops_malformed_ones(settings):
    with Bus(settings, "a") as a, Bus(settings, "b") as b:
        channel = b.subscribe_channel(b.keys.skeleton, HumanSkeleton)
        probe = b.subscribe_latest(b.keys.skeleton, HumanSkeleton)
        first = HumanSkeleton(t=0.5, palm=np.ones(3), elbow=np.zeros(3), shoulder=np.zeros(3),
                              head_pos=np.zeros(3), head_quat=np.array([1.0, 0, 0, 0]))
        deadline = time.monotonic() + 5.0
        while probe.wait(0.05) is None and time.monotonic() < deadline:  # until b's subscriptions are in place
            a.publish(a.keys.skeleton, first)
        channel.drain()
        a.session.put(a.keys.skeleton, b"\xc1 not msgpack")
        for t in (1.0, 2.0, 3.0):
            a.publish(a.keys.skeleton, msgspec.structs.replace(first, t=t))
        got, deadline = [], time.monotonic() + 5.0
        while len(got) < 3 and time.monotonic() < deadline:
            got += channel.drain()
            time.sleep(0.01)
        assert [m.t for m in got] == [1.0, 2.0, 3.0] and channel.drain() == []
        assert b.counters.get("dropped") == 2  # the malformed payload, seen by both subscriptions
