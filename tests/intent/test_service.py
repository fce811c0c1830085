"""The intent service publishes one heatmap per feature frame over Zenoh and survives malformed input."""
import threading
import time

import numpy as np
import pytest

from services.intent.service import IntentService
from shared.runtime.bus import Bus
from shared.contract.codec import packb
from shared.contract.messages import Features, Heatmap
from shared.runtime.service import run_service

from tests.conftest import service_process, wait_reply


def wait_status(bus, timeout=20.0, loaded=False):
    """The service's status; with ``loaded``, once its model has loaded (the status queryable answers
    before that)."""
    return wait_reply(bus, bus.keys.status("intent"), timeout,
                      until=(lambda r: r.data.get("arch") is not None) if loaded else (lambda r: True))


@pytest.fixture
def running_service(settings, small_checkpoint):
    _, path, _ = small_checkpoint
    s = settings.model_copy(update={"intent": settings.intent.model_copy(update={"checkpoint": path})})
    service = IntentService(s)
    stop = threading.Event()
    th = threading.Thread(target=run_service, args=(service, stop), kwargs={"install_signals": False})
    th.start()
    try:
        yield service
    finally:
        stop.set()
        th.join(timeout=10)


def test_every_feature_frame_gets_one_heatmap_stamped_with_its_t_despite_malformed_input(
        settings, running_service, small_checkpoint):
    _, _, ds = small_checkpoint
    sl = slice(int(ds.offsets[0]), int(ds.offsets[0]) + 60)  # two seconds: within the inbox, nothing dropped
    with Bus(settings, "test") as bus:
        wait_status(bus)
        got = bus.subscribe_queue(bus.keys.heatmap, Heatmap)
        time.sleep(0.3)
        pub = bus.publisher(bus.keys.features)
        sent = []
        for k, (t, f, v) in enumerate(zip(ds.t[sl], ds.f[sl], ds.valid[sl])):
            pub.put(Features(t=float(t), f=f, valid=v, frame=k))
            sent.append(float(t))
            if k == 3:
                bus.session.put(bus.keys.features, b"\x93garbage")  # not msgpack
                bus.session.put(bus.keys.features, packb({"v": 1, "t": 1.0}))  # missing fields
                bad = Features(t=float(t), f=np.zeros(3, np.float32), valid=np.ones(3, bool)).to_dict()
                bus.session.put(bus.keys.features, packb(bad))  # wrong feature size for the model
        received = []
        deadline = time.monotonic() + 15
        while len(received) < len(sent) and time.monotonic() < deadline:
            try:
                received.append(got.get(timeout=0.5))
            except Exception:
                pass
        time.sleep(0.3)
        assert got.empty()  # nothing extra (no heatmap for the bad frames)
        assert [h.t for h in received] == sent
        assert all(h.p.shape == (5, 10) and h.episode >= 1 for h in received)
        status = wait_status(bus)
        assert status.ok
        assert status.data["counters"]["dropped"] == 2
        assert status.data["skipped"] == 1
        assert status.data["counters"]["heatmaps"] == len(sent)


def test_the_service_process_starts_and_stops_on_sigterm(router_endpoint, settings, small_checkpoint):
    _, path, _ = small_checkpoint
    with service_process("intent", router_endpoint, HANDOVER_INTENT__CHECKPOINT=str(path)) as proc:
        with Bus(settings, "test") as bus:
            status = wait_status(bus, timeout=30, loaded=True)
            assert status.ok and status.data["placeholder"] is False
            assert status.data["grid"] == [5, 10]
        proc.terminate()
        assert proc.wait(timeout=10) == 0


def test_with_default_settings_the_service_uses_the_shipped_checkpoint(settings):
    from services.intent.checkpoint import DEFAULT_CHECKPOINT

    service = IntentService(settings)
    stop = threading.Event()
    th = threading.Thread(target=run_service, args=(service, stop), kwargs={"install_signals": False})
    th.start()
    try:
        with Bus(settings, "test") as bus:
            status = wait_status(bus, loaded=True)
            assert status.data["checkpoint"] == str(DEFAULT_CHECKPOINT)
            assert status.data["grid"] == [5, 10] and status.data["arch"] == "gru"
    finally:
        stop.set()
        th.join(timeout=10)
