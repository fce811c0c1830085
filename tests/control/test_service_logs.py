"""The control service logs one JSON object per line, uvicorn's lines included (docs/deployment.md)."""
import json
import socket

import httpx

from tests.conftest import free_port, service_process, wait_port


def test_every_line_the_control_service_writes_is_one_json_object(router_endpoint, tmp_path):
    port = free_port()
    with service_process("control", router_endpoint, HANDOVER_CONTROL__PORT=str(port),
                         HANDOVER_CONTROL__DB=str(tmp_path / "h.db")) as proc:
        wait_port(port, timeout=30)
        api = f"http://127.0.0.1:{port}"
        assert httpx.get(f"{api}/trials/12345", timeout=5).status_code == 404
        assert httpx.post(f"{api}/trials", content=b"{not json", timeout=5,
                          headers={"content-type": "application/json"}).status_code == 422
        # a request that is not HTTP at all: uvicorn itself logs it (a warning)
        with socket.create_connection(("127.0.0.1", port)) as s:
            s.sendall(b"\x16\x03\x01 not http\r\n\r\n")
            s.recv(100)
        proc.terminate()
        _, err = proc.communicate(timeout=15)
    lines = [line for line in err.decode().splitlines() if line.strip()]
    assert lines, "the service wrote nothing"
    records = [json.loads(line) for line in lines]  # raises on any line that is not one JSON object
    assert all({"time", "level", "logger", "msg"} <= set(r) for r in records)
    assert any(r["logger"].startswith("uvicorn") for r in records), [r["logger"] for r in records]
