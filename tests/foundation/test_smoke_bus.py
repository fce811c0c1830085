"""The bus carries a typed message between two sessions through a real router."""
import time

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
