"""Bus benchmark: round-trip latency between two processes, the bus helper beside raw zenoh-python.

A second process echoes every ping. Raw: bytes in, the same bytes out, no decoding. Raw+msgpack:
plain msgpack unpack/pack on both sides (what a user without the helper would write). Typed, not
validated: the project's codec turns the payload into a `Features` with its NumPy arrays and back, but
nothing is checked - the floor under any typed helper built on msgpack and NumPy. Helper: a
`Features` message decoded and validated by `Bus.subscribe`, re-encoded by `Publisher.put`, and decoded
again on return. All run in the same session pair, interleaved in rounds, so their ratios are fair on
a noisy machine. Also: decoded messages per second in one process, and each path's compute per
hop in a warm loop (decode + re-encode, what the echo does), which shows how much of a round trip's
difference is the code itself and how much is the cost of waking cold code on a quiet machine. Floor: the helper's p50 at most
1.45 x raw's at both sizes, in the same run; the line that says so gives the load average too.

    python -m bench.bus [--rounds 2000]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import zenoh

from bench.common import free_port, percentiles, print_table, write_results
from shared.contract import codec
from shared.runtime.bus import Bus
from shared.runtime.config import Settings
from shared.contract.messages import Features

SIZES = {"200 B": 25, "100 KB": 25_000}  # float32 entries of Features.f -> encoded size
FLOOR = 1.45  # the validating helper's round trip over raw zenoh-python's, p50, same run


def features(k: int) -> Features:
    return Features(t=1.0, f=np.ones(k, dtype=np.float32), valid=np.ones(k, dtype=bool))


def typed_unvalidated(payload: bytes) -> Features:
    fields = codec.unpackb(payload)
    fields.pop("v")
    return Features(**fields)  # a msgspec Struct: constructing it checks nothing


def encode_unvalidated(msg: Features) -> bytes:
    return codec.packb(msg.to_dict())


def echo(port: int) -> None:
    settings = Settings(zenoh={"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "connect": [f"tcp/127.0.0.1:{port}"]})
    with Bus(settings, "echo") as bus:
        raw_pub = bus.session.declare_publisher(bus.keys.bench("raw_pong"),
                                                congestion_control=zenoh.CongestionControl.BLOCK)
        bus.session.declare_subscriber(bus.keys.bench("raw_ping"),
                                       lambda s: raw_pub.put(s.payload.to_bytes()))
        mp_pub = bus.session.declare_publisher(bus.keys.bench("msgpack_pong"),
                                               congestion_control=zenoh.CongestionControl.BLOCK)
        bus.session.declare_subscriber(bus.keys.bench("msgpack_ping"),
                                       lambda s: mp_pub.put(msgpack.packb(msgpack.unpackb(s.payload.to_bytes()))))
        typed_pub = bus.session.declare_publisher(bus.keys.bench("typed_pong"),
                                                  congestion_control=zenoh.CongestionControl.BLOCK)
        bus.session.declare_subscriber(
            bus.keys.bench("typed_ping"),
            lambda s: typed_pub.put(encode_unvalidated(typed_unvalidated(s.payload.to_bytes()))))
        pub = bus.publisher(bus.keys.bench("bus_pong"))
        bus.subscribe(bus.keys.bench("bus_ping"), Features, pub.put)
        print("ready", flush=True)
        sys.stdin.readline()  # until the parent closes stdin
        raw_pub.undeclare()
        mp_pub.undeclare()
        typed_pub.undeclare()


def measure(rounds: int) -> dict:
    port = free_port()
    settings = Settings(zenoh={"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"], "connect": []})
    with Bus(settings, "bench") as bus:
        child = subprocess.Popen([sys.executable, "-m", "bench.bus", "--echo", str(port)],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().strip() == "ready"
            got = threading.Event()
            raw_pub = bus.session.declare_publisher(bus.keys.bench("raw_ping"),
                                                    congestion_control=zenoh.CongestionControl.BLOCK)
            bus.session.declare_subscriber(bus.keys.bench("raw_pong"), lambda s: (s.payload.to_bytes(), got.set()))
            mp_pub = bus.session.declare_publisher(bus.keys.bench("msgpack_ping"),
                                                   congestion_control=zenoh.CongestionControl.BLOCK)
            bus.session.declare_subscriber(bus.keys.bench("msgpack_pong"),
                                           lambda s: (msgpack.unpackb(s.payload.to_bytes()), got.set()))
            typed_pub = bus.session.declare_publisher(bus.keys.bench("typed_ping"),
                                                      congestion_control=zenoh.CongestionControl.BLOCK)
            bus.session.declare_subscriber(bus.keys.bench("typed_pong"),
                                           lambda s: (typed_unvalidated(s.payload.to_bytes()), got.set()))
            bus_pub = bus.publisher(bus.keys.bench("bus_ping"))
            bus.subscribe(bus.keys.bench("bus_pong"), Features, lambda m: got.set())
            time.sleep(0.5)

            def rtt(send) -> float:
                got.clear()
                t0 = time.perf_counter()
                send()
                if not got.wait(2.0):
                    raise TimeoutError("no echo")
                return time.perf_counter() - t0

            results = {}
            for label, k in SIZES.items():
                msg = features(k)
                payload = msg.encode()
                raw, plain, typed, helper = [], [], [], []
                for r in range(rounds + 100):
                    a = rtt(lambda: raw_pub.put(payload))
                    b = rtt(lambda: mp_pub.put(msgpack.packb(msgpack.unpackb(payload))))
                    c = rtt(lambda: typed_pub.put(encode_unvalidated(msg)))
                    d = rtt(lambda: bus_pub.put(msg))
                    if r >= 100:  # warm-up
                        raw.append(a)
                        plain.append(b)
                        typed.append(c)
                        helper.append(d)
                results[label] = {"bytes": len(payload), "raw_ms": percentiles(raw, 1e3),
                                  "raw_msgpack_ms": percentiles(plain, 1e3),
                                  "typed_unvalidated_ms": percentiles(typed, 1e3), "helper_ms": percentiles(helper, 1e3)}
            raw_pub.undeclare()
            mp_pub.undeclare()
            typed_pub.undeclare()
        finally:
            child.stdin.close()
            child.wait(timeout=10)
    return results


def decode_rate(seconds: float = 1.0) -> float:
    payload = features(25).encode()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(1000):
            Features.decode(payload)
        n += 1000
    return n / (time.perf_counter() - t0)


def warm_compute_us(k: int, n: int = 3000) -> dict[str, float]:
    """Microseconds per echo hop (decode, then encode again) of each path, in a warm loop."""
    msg = features(k)
    payload = msg.encode()
    paths = {"raw_msgpack": lambda: msgpack.packb(msgpack.unpackb(payload)),
             "typed_unvalidated": lambda: encode_unvalidated(typed_unvalidated(payload)),
             "helper": lambda: Features.decode(payload).encode()}
    out = {}
    for name, hop in paths.items():
        t0 = time.perf_counter()
        for _ in range(n):
            hop()
        out[name] = (time.perf_counter() - t0) / n * 1e6
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2000)
    parser.add_argument("--echo", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo(args.echo)
        return
    results = measure(args.rounds)
    rows = []
    for label, r in results.items():
        r["helper_over_raw_p50"] = r["helper_ms"]["p50"] / r["raw_ms"]["p50"]
        r["helper_over_raw_msgpack_p50"] = r["helper_ms"]["p50"] / r["raw_msgpack_ms"]["p50"]
        r["typed_unvalidated_over_raw_p50"] = r["typed_unvalidated_ms"]["p50"] / r["raw_ms"]["p50"]
        rows.append([label, r["bytes"], *(f"{r[k]['p50']:.3f} / {r[k]['p99']:.3f}"
                                          for k in ("raw_ms", "raw_msgpack_ms", "typed_unvalidated_ms", "helper_ms")),
                     *(f"{(r[k] - 1) * 100:+.0f}%" for k in ("typed_unvalidated_over_raw_p50", "helper_over_raw_p50",
                                                             "helper_over_raw_msgpack_p50"))])
    print_table(["message", "bytes", "raw bytes p50/p99 ms", "raw+msgpack p50/p99 ms", "typed, unvalidated p50/p99 ms",
                 "helper p50/p99 ms", "typed vs raw", "helper vs raw", "helper vs raw+msgpack"], rows)
    warm = {label: warm_compute_us(k) for label, k in SIZES.items()}
    print_table(["message", "raw+msgpack hop us", "typed, unvalidated hop us", "helper hop us",
                 "helper round trip - raw, us"],
                [[label, *(f"{w[k]:.1f}" for k in ("raw_msgpack", "typed_unvalidated", "helper")),
                  f"{(results[label]['helper_ms']['p50'] - results[label]['raw_ms']['p50']) * 1e3:.0f}"]
                 for label, w in warm.items()])
    rate = decode_rate()
    print(f"decoded Features messages per second (one process): {rate:,.0f}")
    load = os.getloadavg()
    met = all(r["helper_over_raw_p50"] <= FLOOR for r in results.values())
    print(f"floor: the helper adds at most {(FLOOR - 1) * 100:.0f}% to raw p50 at every size: "
          + ", ".join(f"{label} {(r['helper_over_raw_p50'] - 1) * 100:+.0f}%" for label, r in results.items())
          + f" -> {'met' if met else 'NOT met'} (load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f})")
    write_results("bus", {"rounds": args.rounds, "round_trip": results, "decoded_per_s": rate, "warm_hop_us": warm, "load_average": load,
                          "floor": {"helper_over_raw_p50_max": FLOOR, "met": met}})


if __name__ == "__main__":
    main()
