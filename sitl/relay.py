"""Fault-injecting UDP relay: sits between the SITL (upstream) and the daemon (downstream).

    daemon / ground tool --> [listen] relay [one socket per peer] --> SITL (upstream)
                        <--  down  <--------------------------------  replies

The daemon points its autopilot endpoint at the relay's listen address (``udpout:``); the relay
opens one socket towards the upstream address per downstream peer (so the upstream side sees
each peer as a distinct sender, as it would without the relay) and sends the replies back to
the peer they belong to. The two directions are ``up`` (listen side -> upstream) and ``down``
(upstream -> listen side); each has its own `DirectionFaults`, applied to every datagram in
this order:

1. outage: inside a total-outage window every datagram is dropped;
2. burst loss: a Gilbert-Elliott chain, stepped once per datagram (good -> bad with
   probability `burst_enter`, bad -> good with `burst_exit`; in the bad state a datagram is
   lost with `burst_drop`): mean burst length 1 / `burst_exit` datagrams, long-run fraction in
   the bad state `burst_enter / (burst_enter + burst_exit)`;
3. random loss: independent, probability `drop`;
4. truncation (probability `truncate`): cut to a uniformly drawn shorter length of at least
   one byte (asyncio does not send empty datagrams);
5. corruption (probability `corrupt`): `corrupt_bits` bit flips at uniformly drawn positions;
6. delay: `delay_s` plus a uniform jitter in [-`jitter_s`, +`jitter_s`] (never below zero);
   with `keep_order` a datagram is never delivered before the one received just before it,
   so jitter alone does not reorder (a network path usually keeps order); datagrams closer
   together than the jitter's range then queue behind each other, which lengthens their
   mean delay (turn `keep_order` off for independent delays);
7. reordering (probability `reorder`): the datagram is held back a further `reorder_hold_s`,
   so those sent after it overtake it;
8. duplication (probability `duplicate`): a second copy is delivered right after the first.

Every fault kind draws from its own random stream, seeded from (seed, direction, kind): the
loss pattern at a given seed is the same whether or not delay or duplication are switched on,
so runs with and without a fault differ only by that fault.

`FaultInjector` and `DelayLine` are pure (no sockets, no clock: time is passed in, seconds on
any monotonic clock). `Relay` is the asyncio shell, on the event loop's clock. Run it as

    python -m sitl.relay --listen 127.0.0.1:14600 --upstream 127.0.0.1:5760 \\
        --both drop=0.1 --down delay_s=0.05,jitter_s=0.02 --seed 3 --stats /tmp/relay.json

One JSON line goes to stdout once the socket is bound (``{"event": "listening", "listen":
"HOST:PORT", ...}``, so ``--listen 127.0.0.1:0`` can be used) and one with the counts at exit
(SIGTERM or SIGINT). SIGUSR1 starts a total outage in both directions, `--signal-outage-s`
long, from the moment it arrives.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import heapq
import json
import math
import os
import random
import signal
import sys
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Generic, Literal, TypeVar

Direction = Literal["up", "down"]
DIRECTIONS: Final[tuple[Direction, Direction]] = ("up", "down")
_FAULT_KINDS: Final = ("burst", "drop", "truncate", "corrupt", "delay", "reorder", "duplicate")
_PROBABILITIES: Final = (
    "drop", "burst_enter", "burst_exit", "burst_drop", "reorder", "duplicate", "truncate", "corrupt"
)  # fmt: skip

T = TypeVar("T")


@dataclass(frozen=True)
class Outage:
    """A total outage window: everything in its direction is dropped in [start_s, end_s).

    `start_s` is relative to the relay's start (or, for `FaultInjector.add_outage`, on the
    injector's clock); seconds.
    """

    start_s: float
    duration_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ValueError(f"outage start_s: {self.start_s} must be finite and >= 0")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"outage duration_s: {self.duration_s} must be finite and > 0")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


@dataclass(frozen=True)
class DirectionFaults:
    """The faults of one direction (see the module docstring for their order).

    Probabilities are per datagram, in [0, 1]; times in seconds. The defaults are a perfect
    link.
    """

    drop: float = 0.0
    burst_enter: float = 0.0
    burst_exit: float = 1.0
    burst_drop: float = 1.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    keep_order: bool = True
    reorder: float = 0.0
    reorder_hold_s: float = 0.05
    duplicate: float = 0.0
    truncate: float = 0.0
    corrupt: float = 0.0
    corrupt_bits: int = 1
    outages: tuple[Outage, ...] = ()

    def __post_init__(self) -> None:
        for name in _PROBABILITIES:
            _check_probability(name, getattr(self, name))
        if self.burst_enter > 0.0 and self.burst_exit == 0.0:
            raise ValueError("burst_exit: must be > 0 when burst_enter > 0 (bursts must end)")
        for name in ("delay_s", "jitter_s", "reorder_hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: {value} must be finite and >= 0")
        if self.corrupt_bits < 1:
            raise ValueError(f"corrupt_bits: {self.corrupt_bits} must be >= 1")

    @property
    def expected_loss(self) -> float:
        """Long-run fraction of datagrams lost to bursts and random loss (outages aside)."""
        bad = self.burst_enter / (self.burst_enter + self.burst_exit) if self.burst_enter else 0.0
        burst_loss = bad * self.burst_drop
        return burst_loss + (1.0 - burst_loss) * self.drop


def _check_probability(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name}: {value} is not a probability in [0, 1]")


@dataclass(frozen=True)
class FaultCounts:
    """What one direction's injector did, in datagrams (bytes where named)."""

    received: int = 0
    bytes_in: int = 0
    dropped_outage: int = 0
    dropped_burst: int = 0
    dropped_random: int = 0
    truncated: int = 0
    corrupted: int = 0
    reordered: int = 0
    duplicated: int = 0
    delivered: int = 0

    @property
    def dropped(self) -> int:
        return self.dropped_outage + self.dropped_burst + self.dropped_random


@dataclass(frozen=True)
class Delivery:
    """One datagram to hand on at `at_s` (the injector's clock, seconds)."""

    at_s: float
    data: bytes


class FaultInjector:
    """The faults of one direction as a pure function of datagrams, time and a seed.

    `start_s` is the time, on the caller's clock, that the configured outage windows are
    relative to.
    """

    def __init__(
        self, faults: DirectionFaults, seed: int, direction: str, start_s: float = 0.0
    ) -> None:
        self.faults = faults
        self._rng = {kind: random.Random(f"{seed}/{direction}/{kind}") for kind in _FAULT_KINDS}
        self._outages = [Outage(start_s + o.start_s, o.duration_s) for o in faults.outages]
        self._bad = False
        self._last_in_order_s = -math.inf
        self._counts: dict[str, int] = {f.name: 0 for f in dataclasses.fields(FaultCounts)}

    @property
    def counts(self) -> FaultCounts:
        return FaultCounts(**self._counts)

    @property
    def in_burst(self) -> bool:
        """True while the Gilbert-Elliott chain is in its bad state."""
        return self._bad

    def add_outage(self, start_s: float, duration_s: float) -> None:
        """A total outage from `start_s` (this injector's clock) for `duration_s` seconds."""
        self._outages.append(Outage(start_s, duration_s))

    def in_outage(self, now_s: float) -> bool:
        return any(o.start_s <= now_s < o.end_s for o in self._outages)

    def _draw(self, kind: str, probability: float) -> bool:
        return probability > 0.0 and self._rng[kind].random() < probability

    def _step_burst(self) -> bool:
        """Step the Gilbert-Elliott chain; True if this datagram is lost to a burst."""
        f = self.faults
        if f.burst_enter == 0.0 and not self._bad:
            return False
        rng = self._rng["burst"]
        if self._bad:
            self._bad = rng.random() >= f.burst_exit
        else:
            self._bad = rng.random() < f.burst_enter
        return self._bad and rng.random() < f.burst_drop

    def process(self, data: bytes, now_s: float) -> list[Delivery]:
        """The deliveries (none, one or two) that datagram `data`, received at `now_s`, makes."""
        c = self._counts
        f = self.faults
        c["received"] += 1
        c["bytes_in"] += len(data)
        # Windows that are over can never match again: forget them so the list stays short.
        self._outages = [o for o in self._outages if o.end_s > now_s]
        if self.in_outage(now_s):
            c["dropped_outage"] += 1
            return []
        if self._step_burst():
            c["dropped_burst"] += 1
            return []
        if self._draw("drop", f.drop):
            c["dropped_random"] += 1
            return []
        if len(data) > 1 and self._draw("truncate", f.truncate):
            data = data[: self._rng["truncate"].randrange(1, len(data))]
            c["truncated"] += 1
        if data and self._draw("corrupt", f.corrupt):
            data = _flip_bits(data, f.corrupt_bits, self._rng["corrupt"])
            c["corrupted"] += 1
        delay_s = f.delay_s
        if f.jitter_s > 0.0:
            delay_s += self._rng["delay"].uniform(-f.jitter_s, f.jitter_s)
        at_s = now_s + max(0.0, delay_s)
        if self._draw("reorder", f.reorder):
            at_s += f.reorder_hold_s
            c["reordered"] += 1
        elif f.keep_order:
            at_s = max(at_s, self._last_in_order_s)
            self._last_in_order_s = at_s
        out = [Delivery(at_s, data)]
        if self._draw("duplicate", f.duplicate):
            out.append(Delivery(at_s, data))
            c["duplicated"] += 1
        c["delivered"] += len(out)
        return out


def _flip_bits(data: bytes, bits: int, rng: random.Random) -> bytes:
    buf = bytearray(data)
    for _ in range(bits):
        position = rng.randrange(len(buf) * 8)
        buf[position // 8] ^= 1 << (position % 8)
    return bytes(buf)


class DelayLine(Generic[T]):
    """Items waiting for their delivery time, released in (time, arrival) order.

    A heap keyed by (at_s, sequence number): items due at the same time leave in the order
    they were pushed, which an event loop's timer heap does not promise.
    """

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, T]] = []
        self._seq = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, at_s: float, item: T) -> None:
        heapq.heappush(self._heap, (at_s, self._seq, item))
        self._seq += 1

    @property
    def next_s(self) -> float | None:
        """When the earliest item is due (None when empty)."""
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_s: float) -> list[T]:
        """Every item due at or before `now_s`, in order."""
        due = []
        while self._heap and self._heap[0][0] <= now_s:
            due.append(heapq.heappop(self._heap)[2])
        return due


# ---------------------------------------------------------------- configuration


def parse_address(text: str) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port); ValueError if malformed."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{text!r} is not HOST:PORT")
    return host, int(port)


def parse_fault_spec(text: str) -> dict[str, str]:
    """'drop=0.1,delay_s=0.05' -> {'drop': '0.1', 'delay_s': '0.05'}; keys are checked later."""
    out: dict[str, str] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ValueError(f"{item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def faults_from_spec(spec: dict[str, str], outages: Sequence[Outage] = ()) -> DirectionFaults:
    """Build `DirectionFaults` from KEY=VALUE strings; ValueError naming an unknown or bad key."""
    hints = typing.get_type_hints(DirectionFaults)
    names = [f.name for f in dataclasses.fields(DirectionFaults) if f.name != "outages"]
    kwargs: dict[str, Any] = {}
    for key, text in spec.items():
        if key not in names:
            raise ValueError(f"{key}: unknown fault (one of: {', '.join(names)})")
        kind = hints[key]
        try:
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                kwargs[key] = text.lower() in ("true", "1")
            elif kind is int:
                kwargs[key] = int(text)
            else:
                kwargs[key] = float(text)
        except ValueError:
            raise ValueError(f"{key}: {text!r} is not a {kind.__name__}") from None
    return DirectionFaults(**kwargs, outages=tuple(outages))


def parse_outage(text: str) -> tuple[tuple[Direction, ...], Outage]:
    """'[up:|down:]START_S:DURATION_S' -> the directions and the window."""
    parts = text.split(":")
    directions: tuple[Direction, ...] = DIRECTIONS
    if len(parts) == 3:
        if parts[0] not in DIRECTIONS:
            raise ValueError(f"outage {text!r}: direction must be 'up' or 'down'")
        directions = ("up",) if parts[0] == "up" else ("down",)
        parts = parts[1:]
    if len(parts) != 2:
        raise ValueError(f"outage {text!r}: expected [up:|down:]START_S:DURATION_S")
    try:
        start_s, duration_s = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"outage {text!r}: start and duration must be numbers") from None
    return directions, Outage(start_s, duration_s)


@dataclass(frozen=True)
class RelayConfig:
    """The relay: where it listens, where it forwards, the faults per direction and limits.

    `max_peers` downstream peers get an upstream socket each (datagrams from more are
    dropped and counted); at most `max_in_flight` datagrams wait per direction (more are
    dropped and counted), so a flood cannot grow the relay's memory.
    """

    listen: tuple[str, int]
    upstream: tuple[str, int]
    up: DirectionFaults = field(default_factory=DirectionFaults)
    down: DirectionFaults = field(default_factory=DirectionFaults)
    seed: int = 0
    max_peers: int = 8
    max_in_flight: int = 10_000

    def __post_init__(self) -> None:
        if self.max_peers < 1:
            raise ValueError(f"max_peers: {self.max_peers} must be >= 1")
        if self.max_in_flight < 1:
            raise ValueError(f"max_in_flight: {self.max_in_flight} must be >= 1")

    def faults(self, direction: Direction) -> DirectionFaults:
        return self.up if direction == "up" else self.down


# ---------------------------------------------------------------- asyncio shell


@dataclass(frozen=True)
class DirectionStats:
    """One direction: the injector's counts and the shell's own."""

    faults: FaultCounts
    sent: int
    send_errors: int
    dropped_overflow: int
    in_flight: int

    def as_dict(self) -> dict[str, int]:
        return {
            **dataclasses.asdict(self.faults),
            "dropped": self.faults.dropped,
            "sent": self.sent,
            "send_errors": self.send_errors,
            "dropped_overflow": self.dropped_overflow,
            "in_flight": self.in_flight,
        }


@dataclass(frozen=True)
class RelayStats:
    """Both directions, the peers served and the datagrams from peers beyond `max_peers`."""

    up: DirectionStats
    down: DirectionStats
    peers: int
    dropped_no_route: int

    def as_dict(self) -> dict[str, Any]:
        return {
            "up": self.up.as_dict(),
            "down": self.down.as_dict(),
            "peers": self.peers,
            "dropped_no_route": self.dropped_no_route,
        }


class _Peer:
    """A downstream peer and its socket towards upstream (None until it is open)."""

    def __init__(self, addr: tuple[Any, ...]) -> None:
        self.addr = addr
        self.transport: asyncio.DatagramTransport | None = None
        self.waiting: list[bytes] = []


class _Counters:
    def __init__(self) -> None:
        self.sent = 0
        self.send_errors = 0
        self.dropped_overflow = 0


class _ListenSide(asyncio.DatagramProtocol):
    def __init__(self, relay: Relay) -> None:
        self._relay = relay

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._relay._from_downstream(data, addr)

    def error_received(self, exc: Exception) -> None:
        self._relay._counters["down"].send_errors += 1


class _UpstreamSide(asyncio.DatagramProtocol):
    def __init__(self, relay: Relay, peer: _Peer) -> None:
        self._relay = relay
        self._peer = peer

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._relay._from_upstream(data, self._peer)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the upstream is not (yet) listening.
        self._relay._counters["up"].send_errors += 1


class Relay:
    """The asyncio shell around two `FaultInjector`s; create with `open_relay`."""

    def __init__(self, config: RelayConfig) -> None:
        self.config = config
        self._loop = asyncio.get_running_loop()
        start_s = self._loop.time()
        self._injectors = {
            d: FaultInjector(config.faults(d), config.seed, d, start_s) for d in DIRECTIONS
        }
        self._lines: dict[Direction, DelayLine[tuple[_Peer, bytes]]] = {
            d: DelayLine() for d in DIRECTIONS
        }
        self._timers: dict[Direction, asyncio.TimerHandle | None] = dict.fromkeys(DIRECTIONS)
        self._counters = {d: _Counters() for d in DIRECTIONS}
        self._peers: dict[tuple[Any, ...], _Peer] = {}
        self._opening: set[asyncio.Task[None]] = set()
        self._listen: asyncio.DatagramTransport | None = None
        self._dropped_no_route = 0
        self._closed = False

    async def _open(self) -> None:
        transport, _ = await self._loop.create_datagram_endpoint(
            lambda: _ListenSide(self), local_addr=self.config.listen
        )
        self._listen = transport

    @property
    def listen_address(self) -> tuple[str, int]:
        """The bound listen address (the real port when configured with port 0)."""
        if self._listen is None:
            return self.config.listen
        host, port = self._listen.get_extra_info("sockname")[:2]
        return str(host), int(port)

    @property
    def stats(self) -> RelayStats:
        def one(d: Direction) -> DirectionStats:
            c = self._counters[d]
            return DirectionStats(
                faults=self._injectors[d].counts,
                sent=c.sent,
                send_errors=c.send_errors,
                dropped_overflow=c.dropped_overflow,
                in_flight=len(self._lines[d]),
            )

        return RelayStats(one("up"), one("down"), len(self._peers), self._dropped_no_route)

    def start_outage(self, duration_s: float, directions: Sequence[Direction] = DIRECTIONS) -> None:
        """A total outage from now for `duration_s` seconds."""
        for d in directions:
            self._injectors[d].add_outage(self._loop.time(), duration_s)

    def _from_downstream(self, data: bytes, addr: tuple[Any, ...]) -> None:
        peer = self._peers.get(addr)
        if peer is None:
            if len(self._peers) >= self.config.max_peers:
                self._dropped_no_route += 1
                return
            peer = self._peers[addr] = _Peer(addr)
            task = self._loop.create_task(self._open_upstream(peer))
            self._opening.add(task)
            task.add_done_callback(self._opening.discard)
        self._inject("up", peer, data)

    def _from_upstream(self, data: bytes, peer: _Peer) -> None:
        self._inject("down", peer, data)

    def _inject(self, d: Direction, peer: _Peer, data: bytes) -> None:
        if self._closed:
            return
        line = self._lines[d]
        for delivery in self._injectors[d].process(data, self._loop.time()):
            if len(line) >= self.config.max_in_flight:
                self._counters[d].dropped_overflow += 1
                continue
            line.push(delivery.at_s, (peer, delivery.data))
        self._schedule(d)

    def _schedule(self, d: Direction) -> None:
        next_s = self._lines[d].next_s
        timer = self._timers[d]
        if next_s is None or (timer is not None and timer.when() <= next_s):
            return
        if timer is not None:
            timer.cancel()
        self._timers[d] = self._loop.call_at(next_s, self._release, d, next_s)

    def _release(self, d: Direction, due_s: float) -> None:
        self._timers[d] = None
        # The loop may run a timer up to its clock resolution early: what it was set for is due.
        for peer, data in self._lines[d].pop_due(max(self._loop.time(), due_s)):
            self._send(d, peer, data)
        self._schedule(d)

    def _send(self, d: Direction, peer: _Peer, data: bytes) -> None:
        c = self._counters[d]
        try:
            if d == "down":
                if self._listen is None:
                    return
                self._listen.sendto(data, peer.addr)
            elif peer.transport is None:
                # Its socket is still being opened: keep it, in order, until then.
                peer.waiting.append(data)
                return
            else:
                peer.transport.sendto(data)
        except OSError:
            c.send_errors += 1
            return
        c.sent += 1

    async def _open_upstream(self, peer: _Peer) -> None:
        try:
            transport, _ = await self._loop.create_datagram_endpoint(
                lambda: _UpstreamSide(self, peer), remote_addr=self.config.upstream
            )
        except OSError:
            self._counters["up"].send_errors += len(peer.waiting) + 1
            peer.waiting.clear()
            self._peers.pop(peer.addr, None)
            return
        if self._closed:
            transport.close()
            return
        peer.transport = transport
        waiting, peer.waiting = peer.waiting, []
        for data in waiting:
            self._send("up", peer, data)

    async def close(self) -> None:
        """Stop: datagrams still waiting are dropped (they stay counted as in flight)."""
        self._closed = True
        for timer in self._timers.values():
            if timer is not None:
                timer.cancel()
        for task in list(self._opening):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for peer in self._peers.values():
            if peer.transport is not None:
                peer.transport.close()
        if self._listen is not None:
            self._listen.close()


async def open_relay(config: RelayConfig) -> Relay:
    """Bind the listen socket and start relaying (upstream sockets open per peer)."""
    relay = Relay(config)
    await relay._open()
    return relay


# ---------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    names = ", ".join(f.name for f in dataclasses.fields(DirectionFaults) if f.name != "outages")
    p = argparse.ArgumentParser(
        prog="python -m sitl.relay",
        description="Fault-injecting UDP relay between the SITL (upstream) and the daemon. "
        f"Fault specs are comma-separated KEY=VALUE with keys: {names}.",
    )
    p.add_argument("--listen", required=True, metavar="HOST:PORT", help="bind here (port 0: any)")
    p.add_argument("--upstream", required=True, metavar="HOST:PORT", help="forward to here")
    p.add_argument("--both", default="", metavar="SPEC", help="faults for both directions")
    p.add_argument("--up", default="", metavar="SPEC", help="listen -> upstream (over --both)")
    p.add_argument("--down", default="", metavar="SPEC", help="upstream -> listen (over --both)")
    p.add_argument(
        "--outage",
        action="append",
        default=[],
        metavar="[up:|down:]START_S:DURATION_S",
        help="total outage window, seconds after start (repeatable)",
    )
    p.add_argument(
        "--signal-outage-s",
        type=float,
        default=1.0,
        help="length of the outage SIGUSR1 starts [s] (1.0)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--max-peers", type=int, default=8, help="downstream peers served (8)")
    p.add_argument("--max-in-flight", type=int, default=10_000, help="per direction (10000)")
    p.add_argument("--stats", type=Path, help="write the counts as JSON here, periodically")
    p.add_argument("--stats-period-s", type=float, default=0.5, help="(0.5)")
    return p


def config_from_args(args: argparse.Namespace) -> RelayConfig:
    """The RelayConfig the parsed arguments describe; ValueError naming what is wrong."""
    both = parse_fault_spec(args.both)
    windows: dict[Direction, list[Outage]] = {d: [] for d in DIRECTIONS}
    for text in args.outage:
        directions, window = parse_outage(text)
        for d in directions:
            windows[d].append(window)
    faults = {}
    for d, text in (("up", args.up), ("down", args.down)):
        try:
            faults[d] = faults_from_spec(both | parse_fault_spec(text), windows[d])
        except ValueError as exc:
            raise ValueError(f"--{d}/--both: {exc}") from None
    if not (math.isfinite(args.signal_outage_s) and args.signal_outage_s > 0):
        raise ValueError("--signal-outage-s must be > 0")
    if not args.stats_period_s > 0:
        raise ValueError("--stats-period-s must be > 0")
    return RelayConfig(
        listen=parse_address(args.listen),
        upstream=parse_address(args.upstream),
        up=faults["up"],
        down=faults["down"],
        seed=args.seed,
        max_peers=args.max_peers,
        max_in_flight=args.max_in_flight,
    )


def _write_stats(path: Path, stats: RelayStats) -> None:
    # Written aside and renamed, so a reader never sees half a file.
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(stats.as_dict()))
    os.replace(tmp, path)


def _emit(event: str, **fields: Any) -> None:
    print(json.dumps({"event": event, **fields}), flush=True)


async def _run(
    config: RelayConfig, args: argparse.Namespace, shutdown: asyncio.Event
) -> RelayStats:
    loop = asyncio.get_running_loop()
    relay = await open_relay(config)

    def outage() -> None:
        relay.start_outage(args.signal_outage_s)
        _emit("outage", duration_s=args.signal_outage_s)

    loop.add_signal_handler(signal.SIGUSR1, outage)
    host, port = relay.listen_address
    up_host, up_port = config.upstream
    _emit("listening", listen=f"{host}:{port}", upstream=f"{up_host}:{up_port}")
    try:
        while not shutdown.is_set():
            if args.stats is not None:
                _write_stats(args.stats, relay.stats)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(shutdown.wait(), args.stats_period_s)
    finally:
        loop.remove_signal_handler(signal.SIGUSR1)
        await relay.close()
    stats = relay.stats
    if args.stats is not None:
        _write_stats(args.stats, stats)
    return stats


async def _main_async(config: RelayConfig, args: argparse.Namespace) -> int:
    loop = asyncio.get_running_loop()
    shutdown = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, shutdown.set)
    try:
        stats = await _run(config, args, shutdown)
    except OSError as exc:
        print(f"relay: {exc}", file=sys.stderr)
        return 1
    _emit("counts", **stats.as_dict())
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m sitl.relay`: relay until SIGTERM / SIGINT, then print the counts."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))
    return asyncio.run(_main_async(config, args))


if __name__ == "__main__":
    sys.exit(main())
