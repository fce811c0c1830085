"""The registry is the one table of services and keys: Keys, the docs and the stack all follow it."""
import pytest

from shared.contract.keys import ROOT, Keys
from shared.contract.registry import CRITICAL_SERVICES, SERVICE_NAMES, SERVICES, STREAMS, reads, writes
from tools import docs, keytables
from tools.stack import PROGRAMS


def test_every_stream_of_the_registry_is_a_key_of_every_workcell():
    k = Keys("wc9")
    for s in STREAMS:
        args = ["planner"] * len(s.params)
        key = k.key(s.name, *args)
        assert key == (getattr(k, s.name)(*args) if s.params else getattr(k, s.name))
        assert key.startswith(f"{ROOT}/wc9/") and "{" not in key and "*" not in key


def test_keys_offers_nothing_that_is_not_in_the_registry():
    generic = {"workcell", "key", "pattern", "stream_of", "all", "alive_all", "heartbeat_all"}
    public = {name for name in dir(Keys) if not name.startswith("_")}
    assert public - generic == {s.name for s in STREAMS}


def test_a_parametrised_key_needs_its_parameters_and_a_pattern_matches_them_all():
    k = Keys()
    with pytest.raises(TypeError):
        k.key("camera")
    assert k.pattern("heartbeat") == "handover/wc0/health/*" == k.heartbeat_all
    assert k.status("robot_sim") == "handover/wc0/sim/cmd/status"  # the service's own prefix
    assert k.status("a_tool") == "handover/wc0/a_tool/cmd/status"  # outside the registry: its name


def test_a_key_is_traced_back_to_its_stream():
    k = Keys("wc3")
    assert k.stream_of(k.camera("overhead")).name == "camera"
    assert k.stream_of(k.heartbeat_all).name == "heartbeat"
    assert k.stream_of(k.status("planner")).name == "status" and k.stream_of(k.sim_reset).name == "sim_reset"
    assert k.stream_of("handover/wc3/sim/nothing") is None and k.stream_of(Keys("wc4").clock) is None


def test_every_stream_has_one_message_a_writer_and_known_readers():
    known = set(SERVICE_NAMES) | {"any", "cli"}
    for s in STREAMS:
        assert s.writer in {*SERVICE_NAMES, "every service", "benchmarks"}, s
        assert set(s.readers) <= known, s
        assert (s.message is None) == (s.kind == "liveliness" or s.name == "bench"), s
    assert len({s.name for s in STREAMS}) == len({s.key for s in STREAMS}) == len(STREAMS)


def test_each_service_readme_lists_exactly_what_it_reads_and_writes():
    for name in SERVICE_NAMES:
        table = "\n".join(keytables.service_key_table(name))
        verbs = ("| reads ", "| writes ", "| asks ", "| answers ", "| declares ")
        rows = [line for line in table.splitlines() if line.startswith(verbs)]
        assert len(rows) == len(reads(name)) + len(writes(name)), name
        assert (keytables.ROOT / "services" / name / "README.md").read_text().count(keytables.BEGIN) == 1


def test_the_stack_runs_every_service_of_the_registry_and_losing_one_but_control_fails_a_trial():
    assert PROGRAMS == tuple(s.name for s in SERVICES) and PROGRAMS[0] == "router"
    conf = keytables.supervisord_conf()
    for spec in SERVICES:
        assert f"[program:{spec.name}]" in conf and spec.command in conf
    assert set(CRITICAL_SERVICES) == set(SERVICE_NAMES) - {"control"}


def test_generated_files_are_current():
    assert docs.main(["--check"]) == 0, "run: python -m tools.docs"
