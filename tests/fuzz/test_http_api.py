"""Schemathesis against the control service's own OpenAPI document, every check on: no answer may
be a 500, undocumented, or unlike its documented body, whatever the input.

The app is `create_app` with a real SQLite store and the real `TrialRunner`; its workcell fails each
trial at once (there is no robot in this test: what is fuzzed is the HTTP boundary); likewise a study
that POST /studies starts (validated and checked by the real preflight first) fails at once instead of
running its trials in worker processes (tests/control/test_studies_api.py runs a real one). Bounded: a
few examples per operation, derandomised, ~30 s in all.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import hypothesis
import pytest
import schemathesis

from services.control.app import create_app
from services.control.store import Store
from services.control.studies import StudyManager
from services.control.trials import TrialFailed, TrialRunner
from shared.runtime.config import Settings

TOKEN = "fuzz-token"


class NoRobot:
    """The runner's workcell in this test: every trial fails at its first step."""

    def set_mode(self, mode: str) -> None:
        raise TrialFailed("no robot in the HTTP fuzz test")

    def reset(self, *args, **kwargs) -> None: ...
    def start_placement(self, *args, **kwargs): ...
    def stop(self, reason: str) -> None: ...
    def robot_state(self): return None
    def safety_record(self): return {}


def no_workers(config, out_dir, *, store, study_id, **kwargs) -> None:
    """The studies' runner in this test: every study fails before its first trial."""
    store.set_study_status(study_id, "failed", "no workers in the HTTP fuzz test")


_DB_DIR = tempfile.TemporaryDirectory(prefix="handover-fuzz-")  # schemathesis loads the schema at import
_SETTINGS = Settings(control={"api_token": TOKEN, "db": str(Path(_DB_DIR.name) / "handover.db")})
_STORE = Store(_SETTINGS.control.db)
APP = create_app(_SETTINGS, _STORE, TrialRunner(NoRobot(), _STORE, _SETTINGS.grid),
                 health=lambda: {"control": {"alive": True, "counters": {}}},
                 studies=StudyManager(_SETTINGS, _STORE, run=no_workers))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module", autouse=True)
def _cleanup():
    yield
    _STORE.close()
    _DB_DIR.cleanup()


@schema.parametrize()
@hypothesis.settings(max_examples=25, deadline=None, derandomize=True, database=None,
                     suppress_health_check=list(hypothesis.HealthCheck))
def test_every_operation_answers_as_documented(case):
    case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"})
