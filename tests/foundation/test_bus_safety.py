"""The bus never hangs the interpreter: at exit with callbacks declared, or after a fork."""
import os
import subprocess
import sys
import textwrap

import pytest

from tests.conftest import ROOT

PEER = 'Settings(zenoh={"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "connect": []})'


def run_snippet(code: str, timeout: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def test_a_process_that_forgets_to_close_its_bus_still_exits():
    out = run_snippet(f"""
        from shared.runtime.bus import Bus
        from shared.runtime.config import Settings
        from shared.contract.messages import HumanSkeleton, StatusRequest, Reply
        bus = Bus({PEER}, "forgetful").open()
        bus.subscribe(bus.keys.skeleton, HumanSkeleton, lambda m: None)
        bus.queryable(bus.keys.status("forgetful"), StatusRequest, lambda r: Reply(t=0.0, ok=True))
        print("leaving")
    """)
    assert out.returncode == 0 and "leaving" in out.stdout


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_gets_a_clear_error_instead_of_a_hang():
    out = run_snippet(f"""
        import os
        from shared.runtime.bus import Bus, BusError
        from shared.runtime.config import Settings
        bus = Bus({PEER}, "parent").open()
        pid = os.fork()
        if pid == 0:
            try:
                Bus({PEER}, "child").open()
                os._exit(3)
            except BusError:
                os._exit(0)
        _, status = os.waitpid(pid, 0)
        print("child", os.waitstatus_to_exitcode(status))
        bus.close()
    """)
    assert out.returncode == 0, out.stderr
    assert "child 0" in out.stdout
