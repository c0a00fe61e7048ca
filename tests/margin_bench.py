"""Benchmark: what the delay margin's computations while flying do to the handling of a state.

The daemon's event loop handles the autopilot's datagrams (the control step runs in that
handling) and, every `tick_s`, its core's tick, in which the margin's watch looks once a
second and computes again when a delay moved (`rov_companion.daemon.margin_watch`). This runs
that shape on 127.0.0.1: another process sends a datagram every 100 ms carrying its send
instant (CLOCK_MONOTONIC, shared by the processes); an asyncio DatagramProtocol takes it and
notes how long after its sending it was handled. Once a second, 2 ms before a datagram is due
(the worst phase: in the daemon the look's phase against the states is arbitrary), the
event loop calls `MarginWatch.watch` with a position age that changed (so every look
computes), for the shipped service file: once with the margin computed in the call and once
on a thread of its own (the daemon's way; the result is taken at the next look). Prints JSON:
the handling delay's percentiles [ms], the looks and the margins computed.

    python -m tests.margin_bench [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import struct
import sys
import time
from concurrent.futures import Executor, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from rov_companion.daemon.config_files import load_service_config
from rov_companion.daemon.delays import DelayMeter
from rov_companion.daemon.margin_watch import (
    MARGIN_SWITCH_INTERVAL_S,
    WATCH_PERIOD_S,
    MarginWatch,
)
from rov_companion.mavlink.session_types import Passthrough

SHIPPED = Path(__file__).resolve().parents[1] / "configs" / "service.yaml"
PERIOD_S = 0.1
# A look of the watch is made this long before a datagram is due [s].
LOOK_BEFORE_S = 0.002
# The sender: a datagram every PERIOD_S on the monotonic grid, its send instant [ns] inside.
_SENDER = """
import socket, struct, sys, time
port, period_s, count = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.monotonic()
for k in range(count):
    time.sleep(max(0.0, t0 + (k + 1) * period_s - time.monotonic()))
    s.sendto(struct.pack("<q", time.monotonic_ns()), ("127.0.0.1", port))
"""


class _Receiver(asyncio.DatagramProtocol):
    """Notes each datagram's handling delay; after every tenth, a look of the watch is due
    LOOK_BEFORE_S before the next datagram (a look that computes then overlaps its handling)."""

    def __init__(self, watch: MarginWatch) -> None:
        self.delays_ms: list[float] = []
        self.watch = watch
        self.looks = 0
        self.computed = 0

    def datagram_received(self, data: bytes, addr: Any) -> None:
        (sent_ns,) = struct.unpack("<q", data[:8])
        self.delays_ms.append((time.monotonic_ns() - sent_ns) * 1e-6)
        if len(self.delays_ms) % 10 == 0:
            asyncio.get_running_loop().call_later(PERIOD_S - LOOK_BEFORE_S, self.look)

    def look(self) -> None:
        """One look a second on the watch's clock; the position's age moves by 50 ms each
        time, so every look computes (in the call, or hands it to the thread)."""
        self.looks += 1
        before = self.watch.result
        age_s = 0.05 if self.looks % 2 else 0.1
        self.watch.watch(self.looks * WATCH_PERIOD_S, [age_s] * 5)
        if self.watch.result is not before:
            self.computed += 1


async def _run(seconds: float, executor: Executor | None) -> dict[str, Any]:
    config = load_service_config(SHIPPED)
    outputs = tuple(
        Passthrough(o.servo_output, o.rc_channel) for o in config.vehicle.thrusters.outputs
    )
    watch = MarginWatch(config, DelayMeter(outputs), executor)
    loop = asyncio.get_running_loop()
    transport, receiver = await loop.create_datagram_endpoint(
        lambda: _Receiver(watch), local_addr=("127.0.0.1", 0)
    )
    port = transport.get_extra_info("sockname")[1]
    count = round(seconds / PERIOD_S)
    sender = await asyncio.create_subprocess_exec(
        sys.executable, "-c", _SENDER, str(port), str(PERIOD_S), str(count)
    )
    try:
        await asyncio.wait_for(sender.wait(), seconds + 30.0)
        await asyncio.sleep(2 * PERIOD_S)
    finally:
        transport.close()
    d = np.array(receiver.delays_ms)
    return {
        "datagrams": int(d.size),
        "looks": receiver.looks,
        "margins_computed": receiver.computed,
        "handling_delay_ms": {
            "p50": round(float(np.percentile(d, 50)), 3),
            "p99": round(float(np.percentile(d, 99)), 3),
            "max": round(float(d.max()), 3),
            "over_5ms": int(np.sum(d > 5.0)),
        },
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.margin_bench", description=__doc__)
    p.add_argument("--seconds", type=float, default=20.0, help="each run's length [s] (20)")
    args = p.parse_args(argv)
    inline = asyncio.run(_run(args.seconds, None))
    runs = {"in_the_call": inline}
    default_s = sys.getswitchinterval()
    for interval_s in (default_s, MARGIN_SWITCH_INTERVAL_S):
        sys.setswitchinterval(interval_s)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="margin") as executor:
            runs[f"on_a_thread_switch_{interval_s * 1e3:g}ms"] = asyncio.run(
                _run(args.seconds, executor)
            )
    sys.setswitchinterval(default_s)
    print(json.dumps(runs, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
