"""The control service's HTTP API in-process (FastAPI's TestClient): 401, 422, 409 and 404.

The app is services/control/app.py's own `create_app` with a real SQLite store in tmp_path and the
real `TrialRunner`; only the workcell (the runner's view of the rest of the system, over Zenoh in
the service) is a fake that holds a started trial at its first step until the test lets it go.
tests/control/test_trials_end_to_end.py checks the same answers through the whole stack.
"""
from __future__ import annotations

import threading
import time

import pytest
from fastapi.testclient import TestClient

from services.control.app import create_app
from services.control.store import Store
from services.control.trials import TrialRunner
from shared.runtime.config import Settings

TOKEN = "test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class GatedWorkcell:
    """A workcell whose first call of a trial (set_mode) blocks until ``gate`` is set."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.entered = threading.Event()
        self.calls: list[str] = []

    def set_mode(self, mode: str) -> None:
        self.calls.append(f"set_mode {mode}")
        self.entered.set()
        assert self.gate.wait(30.0), "the test never let the trial go on"

    def reset(self, seed, rate, participant_seed=0, style=None) -> None:
        self.calls.append("reset")

    def start_placement(self, cell, participant_seed, style, seed, placement_id):
        raise AssertionError("no placement should start: the tests abort before")

    def stop(self, reason: str) -> None:
        self.calls.append(f"stop {reason}")

    def robot_state(self):
        return None

    def safety_record(self):
        return {}


@pytest.fixture
def workcell():
    wc = GatedWorkcell()
    yield wc
    wc.gate.set()  # never leave a trial thread blocked


@pytest.fixture
def store(tmp_path):
    st = Store(tmp_path / "handover.db")
    yield st
    st.close()


def make_client(store, workcell, api_token=TOKEN):
    settings = Settings(control={"api_token": api_token, "db": str(store.path)})
    runner = TrialRunner(workcell, store, settings.grid)
    app = create_app(settings, store, runner, health=lambda: {"control": {"alive": True}})
    return TestClient(app), runner


@pytest.fixture
def app(store, workcell):
    c, runner = make_client(store, workcell)
    with c:
        yield c, runner


@pytest.fixture
def client(app):
    return app[0]


def wait_finished(runner, store, trial_id, timeout=10.0):
    """The trial's final row, once the runner's thread is done with it (no trial current any more)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if runner.current_trial is None:
            return store.trial(trial_id)
        time.sleep(0.01)
    raise TimeoutError(f"trial {trial_id} still runs ({store.trial(trial_id)['status']})")


@pytest.mark.parametrize("body, fragment", [
    ({"mode": "sideways"}, "mode"),
    ({"mode": "reactive", "slots": []}, "slots"),
    ({"mode": "reactive", "slots": [[9, 0]]}, "outside"),
    ({"mode": "reactive", "slots": [[0, 10]]}, "outside"),
    ({"mode": "reactive", "slots": [[0, 0], [-1, 3]]}, "slot 1"),
    ({"mode": "reactive", "sim_rate": -1}, "sim_rate"),
    ({"mode": "reactive", "sim_rate": 101}, "sim_rate"),
    ({"mode": "reactive", "sim_rate": 87}, "less than or equal to 4"),  # it would trip the watchdog
    ({"mode": "reactive", "slot_count": 0}, "slot_count"),
    ({"mode": "reactive", "participant_seed": -2}, "participant_seed"),
    ({"slots": [[1, 1]]}, "mode"),
    ({"mode": "reactive", "style": {"wingspan": 2.0}}, "unknown style field 'wingspan'"),
    ({"mode": "reactive", "style": {"rest": "standing"}}, "style.rest"),
    ({"mode": "reactive", "style": {"p_hesitate": 1.5}}, "style.p_hesitate is a probability"),
])
def test_invalid_trial_requests_get_422_with_a_clear_message_and_store_nothing(client, store, workcell, body, fragment):
    r = client.post("/trials", json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    assert fragment in r.text
    assert store.trials() == [] and workcell.calls == []


def test_a_request_that_is_not_json_gets_422(client, store):
    r = client.post("/trials", content=b"mode=reactive", headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 422
    assert store.trials() == []


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN},
                                     {"Authorization": f"bearer {TOKEN}"}])
def test_mutating_requests_without_the_right_token_get_401_and_change_nothing(client, store, workcell, headers):
    r = client.post("/trials", json={"mode": "reactive", "slots": [[1, 1]]}, headers=headers)
    assert r.status_code == 401 and "token" in r.json()["detail"]
    assert client.post("/trials/1/abort", headers=headers).status_code == 401
    assert store.trials() == [] and workcell.calls == []
    # reading needs no token
    assert client.get("/trials", headers=headers).status_code == 200
    assert client.get("/metrics", headers=headers).status_code == 200
    assert client.get("/export.csv", headers=headers).status_code == 200
    assert client.get("/health", headers=headers).json() == {"control": {"alive": True}}


def test_the_token_is_checked_before_the_body(client):
    assert client.post("/trials", json={"mode": "sideways"}).status_code == 401


def test_without_a_configured_token_no_header_is_needed(store, workcell):
    c, runner = make_client(store, workcell, api_token=None)
    with c:
        r = c.post("/trials", json={"mode": "reactive", "slots": [[1, 1]]})
        assert r.status_code == 201, r.text
        assert workcell.entered.wait(10.0)
        assert c.post(f"/trials/{r.json()['id']}/abort").status_code == 200
        workcell.gate.set()
        assert wait_finished(runner, store, r.json()["id"])["status"] == "aborted"


def test_a_second_trial_while_one_runs_gets_409_then_abort_frees_the_workcell(app, store, workcell):
    client, runner = app
    r = client.post("/trials", json={"mode": "preemptive", "slots": [[2, 3], [0, 8]], "participant_seed": 3},
                    headers=AUTH)
    assert r.status_code == 201, r.text
    created = r.json()
    assert created["status"] == "pending" and created["slots"] == [[2, 3], [0, 8]]
    first = created["id"]
    assert workcell.entered.wait(10.0)
    assert client.get(f"/trials/{first}").json()["status"] == "running"

    busy = client.post("/trials", json={"mode": "reactive", "slots": [[1, 1]]}, headers=AUTH)
    assert busy.status_code == 409
    assert f"trial {first} is still running" in busy.json()["detail"]
    assert [t["id"] for t in client.get("/trials").json()] == [first]  # the refused trial was not stored

    assert client.post("/trials/9999/abort", headers=AUTH).status_code == 404
    r = client.post(f"/trials/{first}/abort", headers=AUTH)
    assert r.status_code == 200 and r.json() == {"id": first, "abort": "requested"}
    workcell.gate.set()
    trial = wait_finished(runner, store, first)
    assert trial["status"] == "aborted" and trial["reason"] == "aborted by request"
    assert trial["placements"] == []
    assert workcell.calls == ["set_mode preemptive", "reset", "stop trial aborted"]

    again = client.post(f"/trials/{first}/abort", headers=AUTH)
    assert again.status_code == 409 and "not running (status aborted)" in again.json()["detail"]
    workcell.gate.clear()
    workcell.entered.clear()
    r = client.post("/trials", json={"mode": "reactive", "slots": [[1, 1]]}, headers=AUTH)
    assert r.status_code == 201 and r.json()["id"] == first + 1
    assert workcell.entered.wait(10.0)
    assert client.post(f"/trials/{first + 1}/abort", headers=AUTH).status_code == 200
    workcell.gate.set()
    assert wait_finished(runner, store, first + 1)["status"] == "aborted"


def test_a_pending_trial_left_in_the_store_also_blocks_a_new_one(client, store, workcell):
    left = store.create_trial("reactive", {"slots": [[0, 0]]})
    busy = client.post("/trials", json={"mode": "reactive", "slots": [[1, 1]]}, headers=AUTH)
    assert busy.status_code == 409 and f"trial {left} is still pending" in busy.json()["detail"]
    assert workcell.calls == []


def test_unknown_trials_get_404(client):
    assert client.get("/trials/1").status_code == 404
    r = client.get("/metrics", params={"trial": [1, 2]})
    assert r.status_code == 404 and "1, 2" in r.json()["detail"]


@pytest.mark.parametrize("body, fragment", [
    (b'{"mode": "reactive", "sim_rate": NaN}', "sim_rate"),
    (b'{"mode": "reactive", "sim_rate": Infinity}', "sim_rate"),
    (b'{"mode": "reactive", "sim_rate": 1e999}', "sim_rate"),
    (b'{"mode": "reactive", "sim_rate": 1e-300}', "sim_rate"),
    (b'{"mode": "reactive", "seed": 9223372036854775808}', "seed"),
    (b'{"mode": "reactive", "participant_seed": 4294967296}', "participant_seed"),
    (b'{"mode": "reactive", "slots": [' + b", ".join([b"[1, 1]"] * 201) + b"]}", "slots"),
])
def test_out_of_range_numbers_and_oversized_bodies_get_422_never_a_500(client, store, workcell, body, fragment):
    r = client.post("/trials", content=body, headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert fragment in r.text and r.json()["detail"]
    assert store.trials() == [] and workcell.calls == []


@pytest.mark.parametrize("trial_id", [0, 2**63, 2**64 + 5])
def test_ids_no_trial_can_have_get_404(client, trial_id):
    assert client.get(f"/trials/{trial_id}").status_code == 404
    assert client.post(f"/trials/{trial_id}/abort", headers=AUTH).status_code == 404
    assert client.get(f"/metrics?trial={max(trial_id, 2**63)}").status_code == 422


def test_the_openapi_document_describes_the_token_and_every_error_answer(client):
    doc = client.get("/openapi.json").json()
    schemes = doc["components"]["securitySchemes"]
    assert any(s["type"] == "http" and s["scheme"].lower() == "bearer" for s in schemes.values())
    paths = doc["paths"]
    assert {"401", "409", "422"} <= set(paths["/trials"]["post"]["responses"])
    assert {"401", "404", "409", "422"} <= set(paths["/trials/{trial_id}/abort"]["post"]["responses"])
    assert {"404", "422"} <= set(paths["/trials/{trial_id}"]["get"]["responses"])
    assert paths["/trials"]["post"]["security"] and "security" not in paths["/trials"]["get"]
