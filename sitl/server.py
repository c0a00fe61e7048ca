"""The simulator's asyncio shell: sockets, peers and the clock around the pure core.

A UDP endpoint (and optionally a TCP server) speaking MAVLink 2 as system 1 / component 1
through `sitl.link` (pymavlink's codec with ArduPilot's signing rules); the set of peers it
sends to (every address that sent to it, plus the configured `out` peers); and the clock:
real time at `speed` x, or lockstep, where each RC_CHANNELS_OVERRIDE from the GCS system id
advances one step: while the client drives the vehicle each state waits for its reply (up to
a counted, logged time-out), while it is idle the clock runs on at `speed` x, with the world
held still in those idle steps when `clock.lockstep_freeze_idle` is on (`sitl.lockstep` has the
rule). In lockstep each state sent ends with a NAMED_VALUE_INT "LOCKSTEP" (time_boot_ms: the
state's ATTITUDE's): the state is all out. A client names the state an override answers with a
NAMED_VALUE_INT "LOCKSTEP" just before it, or answers a state it has no override for with a
NAMED_VALUE_INT "LOCKWAIT" (time_boot_ms: that state's): while it drives, the step is taken
at once; while it is idle, the idle clock waits for it. The vehicle itself is
`sitl.vehicle.Simulator`.

A reboot of the autopilot is a restart of its process, as with ArduPilot: the TCP clients are
dropped and the TCP port refuses connections until the autopilot is up again (the UDP port
stays bound, as a router in front of the autopilot would).
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
from collections.abc import Callable
from typing import Final

from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from sitl.autopilot.messages import COMPONENT_ID, SYSTEM_ID
from sitl.config import SitlConfig, parse_address
from sitl.link import Decoded, MavlinkLink
from sitl.lockstep import LockstepPacer, StepKind, drives_a_channel
from sitl.truthlog import TruthLogWriter
from sitl.vehicle import Simulator

_MAX_LEARNED_PEERS: Final = 32
_TCP_WRITE_BUFFER_LIMIT: Final = 1 << 20
# The name of the NAMED_VALUE_INT a lockstep client sends before an override to say which
# state (time_boot_ms) it answers (sitl.lockstep rule 4; the daemon's `loop.lockstep_echo`).
# The same name marks the end of each state the simulator sends (rule 5), and a client's
# "LOCKWAIT" answers a state with no override (rule 5).
ANSWER_NAME: Final = "LOCKSTEP"
WAIT_NAME: Final = "LOCKWAIT"
# How many more steps a driven lockstep step may take to bring a state (`_lockstep_step`).
MAX_EMPTY_STEPS: Final = 10


def _lockstep_name(msg: Message) -> str:
    """The name of a NAMED_VALUE_INT ("" for any other message)."""
    if msg.get_type() != "NAMED_VALUE_INT":
        return ""
    return str(msg.name).rstrip("\x00")


def _state_end(time_boot_ms: int) -> Message:
    """The marker after a state's messages (rule 5)."""
    return mav.MAVLink_named_value_int_message(time_boot_ms, ANSWER_NAME.encode(), 0)


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple[str, int]], None]) -> None:
        self._on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP "port unreachable" from a peer that is not listening (yet): keep serving.
        pass


class SitlServer:
    """MAVLink over UDP/TCP around a `Simulator`, with the real-time or lockstep clock.

    `truth_log` (the one `sim` writes) gets the count of lockstep time-outs.
    """

    def __init__(
        self, sim: Simulator, config: SitlConfig, truth_log: TruthLogWriter | None = None
    ) -> None:
        self._sim = sim
        self._truth_log = truth_log
        self._clock = config.clock
        self._network = config.network
        self._link = MavlinkLink(SYSTEM_ID, COMPONENT_ID, require_signing=config.signing.require)
        self._link.use_key(sim.autopilot.signing_key)
        self._fixed_peers = [parse_address(a) for a in config.network.out]
        self._learned_peers: dict[tuple[str, int], None] = {}
        self._tcp_writers: list[asyncio.StreamWriter] = []
        self._tcp_tasks: set[asyncio.Task[None]] = set()
        self._tcp_server: asyncio.Server | None = None
        self._tcp_bound: tuple[str, int] | None = None
        self._rebooting = False
        self._udp: asyncio.DatagramTransport | None = None
        self._pacer: LockstepPacer | None = None
        self._pacer_changed = asyncio.Event()
        self._last_step_wall_s = 0.0
        self._answers_ms: int | None = None
        self._state_sent_ms = 0
        self._states_sent = 0
        self._arrival: asyncio.TimerHandle | None = None

    @property
    def lockstep_timeouts(self) -> int:
        """Lockstep time-outs so far (0 in real time)."""
        return 0 if self._pacer is None else self._pacer.timeouts

    @property
    def lockstep_waits(self) -> int:
        """States the client answered with a wait (0 in real time)."""
        return 0 if self._pacer is None else self._pacer.waits

    @property
    def lockstep_idle_waits(self) -> int:
        """Idle steps taken on a state the client did not handle in time (0 in real time)."""
        return 0 if self._pacer is None else self._pacer.idle_waits

    @property
    def link(self) -> MavlinkLink:
        """The vehicle's end of the link (its counts of accepted and refused frames)."""
        return self._link

    # ----------------------------------------------------------------- sending
    def _write(self, frame: bytes) -> None:
        if self._udp is not None:
            for peer in (*self._fixed_peers, *self._learned_peers):
                self._udp.sendto(frame, peer)
        for writer in list(self._tcp_writers):
            if writer.transport.get_write_buffer_size() > _TCP_WRITE_BUFFER_LIMIT:
                self._tcp_writers.remove(writer)
                writer.close()
            else:
                writer.write(frame)

    def _send(self, messages: list[Message]) -> None:
        """Send to every peer; a state (an ATTITUDE) among them ends with the marker (rule 5)."""
        state = False
        for msg in messages:
            if msg.get_type() == "ATTITUDE":
                # The newest state the client has: with transport latency, older than the
                # autopilot's present by that latency (the lockstep's rule 4 compares with it).
                self._state_sent_ms = int(msg.time_boot_ms)
                state = True
                self._states_sent += 1
                if self._pacer is not None:
                    self._pacer.on_state_sent()
            self._write(self._link.encode(msg))
        if state and self._pacer is not None:
            self._write(self._link.encode(_state_end(self._state_sent_ms)))

    # ----------------------------------------------------------------- receiving
    def _now_us(self) -> int:
        """Simulated time of an arriving message: the present step, plus the wall time since
        it in real time (never past the next step)."""
        if self._clock.lockstep:
            return self._sim.time_us
        elapsed_s = asyncio.get_running_loop().time() - self._last_step_wall_s
        step_us = round(self._clock.realtime_step_s * 1e6)
        return self._sim.time_us + min(
            step_us - 1, max(0, round(elapsed_s * self._clock.speed * 1e6))
        )

    def _handle(self, messages: Decoded) -> None:
        for msg, mavlink2 in messages:
            from_gcs = msg.get_srcSystem() == self._sim.autopilot.gcs_sysid
            name = _lockstep_name(msg) if self._pacer is not None and from_gcs else ""
            if name == ANSWER_NAME:
                # The client names the state its next override answers (sitl.lockstep rule 4).
                self._answers_ms = int(msg.time_boot_ms)
                continue
            if name == WAIT_NAME and self._pacer is not None:
                # No override for that state: step on the outputs as they are (rule 5).
                now_s = asyncio.get_running_loop().time()
                if self._pacer.on_wait(now_s, int(msg.time_boot_ms), self._state_sent_ms):
                    self._lockstep_step()
                self._pacer_changed.set()
                continue
            answers_ms = self._answers_ms if from_gcs else None
            if from_gcs:
                self._answers_ms = None  # it names the state for the GCS's next message only
            self._send(self._sim.receive(msg, mavlink2, self._now_us()))
            self._follow_reboot()
            # A key from SETUP_SIGNING is in force from the next datagram on.
            self._link.use_key(self._sim.autopilot.signing_key)
            if self._pacer is not None and from_gcs and msg.get_type() == "RC_CHANNELS_OVERRIDE":
                channels = [getattr(msg, f"chan{n}_raw", 0) for n in range(1, 19)]
                now_s = asyncio.get_running_loop().time()
                present_ms = self._state_sent_ms
                if self._pacer.on_override(
                    now_s, drives_a_channel(channels), answers_ms, present_ms
                ):
                    self._lockstep_step()
                self._pacer_changed.set()

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        peer = (addr[0], addr[1])
        if peer not in self._fixed_peers:
            self._learned_peers.pop(peer, None)
            self._learned_peers[peer] = None
            while len(self._learned_peers) > _MAX_LEARNED_PEERS:
                del self._learned_peers[next(iter(self._learned_peers))]
        self._handle(self._link.decode(data))
        self._schedule_arrival()

    async def _on_tcp_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        parser = self._link.new_parser()
        self._tcp_writers.append(writer)
        task = asyncio.current_task()
        if task is not None:
            self._tcp_tasks.add(task)
        try:
            while data := await reader.read(4096):
                messages = self._link.parse(parser, data)
                if messages is None:
                    parser = self._link.new_parser()
                else:
                    self._handle(messages)
        except ConnectionError:
            pass
        finally:
            if writer in self._tcp_writers:
                self._tcp_writers.remove(writer)
            writer.close()
            if task is not None:
                self._tcp_tasks.discard(task)

    # ----------------------------------------------------------------- reboots
    def _follow_reboot(self) -> None:
        """Drop the TCP clients and stop listening when a reboot begins; listen again after."""
        rebooting = self._sim.autopilot.rebooting
        if rebooting == self._rebooting:
            return
        self._rebooting = rebooting
        if rebooting and self._pacer is not None:
            # The client cannot answer the states a rebooting autopilot does not send.
            self._pacer.idle()
            self._pacer_changed.set()
        if rebooting:
            if self._tcp_server is not None:
                self._tcp_server.close()
                self._tcp_server = None
            for writer in self._tcp_writers:
                writer.close()  # what was written (the reboot's COMMAND_ACK) goes out first
            self._tcp_writers.clear()
        elif self._tcp_bound is not None:
            task = asyncio.get_running_loop().create_task(self._listen_again())
            self._tcp_tasks.add(task)
            task.add_done_callback(self._tcp_tasks.discard)

    async def _listen_again(self) -> None:
        if self._tcp_bound is None:
            return
        try:
            await self._listen_tcp(*self._tcp_bound)
        except OSError as exc:
            print(f"rov-sitl: TCP port lost at the reboot: {exc}", file=sys.stderr, flush=True)

    async def _listen_tcp(self, host: str, port: int) -> tuple[str, int]:
        server = await asyncio.start_server(self._on_tcp_client, host, port)
        self._tcp_server = server
        bound = server.sockets[0].getsockname()
        self._tcp_bound = (str(bound[0]), int(bound[1]))
        return self._tcp_bound

    # ----------------------------------------------------------------- clock
    def _step(self, dt_s: float, world: bool = True, idle: bool = False) -> None:
        """One step; `world` False holds the vehicle and its surroundings still (an idle step
        with `clock.lockstep_freeze_idle`, `idle` True, or a driven one before it may move)."""
        self._last_step_wall_s = asyncio.get_running_loop().time()
        self._send(self._sim.step(dt_s, world=world, idle=idle))
        self._follow_reboot()
        self._schedule_arrival()

    def _schedule_arrival(self) -> None:
        """In real time, a message on its way (transport latency) that arrives before the next
        step is sent at its arrival, on the wall clock; in lockstep the steps end at arrivals."""
        if self._clock.lockstep or self._arrival is not None:
            return
        due_us = self._sim.next_arrival_us()
        step_us = round(self._clock.realtime_step_s * 1e6)
        if due_us is None or due_us >= self._sim.time_us + step_us:
            return
        loop = asyncio.get_running_loop()
        wait_s = (due_us - self._sim.time_us) * 1e-6 / self._clock.speed
        self._arrival = loop.call_at(self._last_step_wall_s + wait_s, self._deliver, due_us)

    def _deliver(self, due_us: int) -> None:
        self._arrival = None
        self._send(self._sim.arrived(due_us))
        self._schedule_arrival()

    def _lockstep_step(self, idle: bool = False) -> None:
        """One lockstep step: to the arrival of the next state (ATTITUDE) on its way when
        transport latency puts it inside the step, so each state is awaited at the instant it
        arrives on the simulated clock; else one `lockstep_step_s`. The world is held still
        over an idle step with `clock.lockstep_freeze_idle`, and over a driven one before the
        held world may move again (`Simulator.may_resume`). A driven step that brings no state
        (the client would have nothing to answer) while messages are on their way (transport
        latency) goes on to the next state, on the same answer, up to MAX_EMPTY_STEPS more
        steps: the first answer to a held world comes before the next state is made (its idle
        states come a position interval apart, `Simulator.step`)."""
        for _ in range(1 if idle else 1 + MAX_EMPTY_STEPS):
            sent = self._states_sent
            step_s = self._clock.lockstep_step_s
            arrival_us = self._sim.next_state_us(round(step_s * 1e6))
            if arrival_us is not None:
                step_s = (arrival_us - self._sim.time_us) * 1e-6
            held = idle and self._clock.lockstep_freeze_idle
            self._step(step_s, world=not held and self._sim.may_resume(), idle=held)
            if self._states_sent > sent or self._sim.next_arrival_us() is None:
                return  # a state came, or none is on its way (no transport latency)

    def _timed_out(self) -> None:
        """A reply not awaited to its end: said on stderr, counted in the truth log's rows."""
        assert self._pacer is not None
        count = self._pacer.timeouts
        if self._truth_log is not None:
            self._truth_log.lockstep_timeouts = count
        print(
            f"rov-sitl: lockstep time-out: no reply to the state at "
            f"{self._sim.time_us / 1e6:.3f} s within {self._clock.lockstep_reply_s:g} s "
            f"of wall time (time-out {count}); the step ran on the outputs as they were",
            file=sys.stderr,
            flush=True,
        )

    async def _run_realtime(self) -> None:
        loop = asyncio.get_running_loop()
        step_s = self._clock.realtime_step_s
        period_s = step_s / self._clock.speed
        anchor_s, k = loop.time(), 0
        while True:
            k += 1
            delay_s = anchor_s + k * period_s - loop.time()
            if delay_s < -1.0:
                # More than a second behind (machine suspended or overloaded): do not burst.
                anchor_s, k, delay_s = loop.time(), 0, 0.0
            await asyncio.sleep(max(0.0, delay_s))
            self._step(step_s)

    async def _run_lockstep(self, pacer: LockstepPacer) -> None:
        loop = asyncio.get_running_loop()
        while True:
            self._pacer_changed.clear()
            delay_s = pacer.deadline_s() - loop.time()
            if delay_s > 0.0:
                # An override (stepping or not) moves the deadline: wait again from it.
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._pacer_changed.wait(), timeout=delay_s)
                continue
            waits = pacer.idle_waits
            kind = pacer.on_deadline(loop.time())
            if kind is StepKind.TIMEOUT:
                self._timed_out()
            elif pacer.idle_waits > waits:
                print(
                    f"rov-sitl: lockstep: the state at {self._sim.time_us / 1e6:.3f} s was not "
                    f"handled within {self._clock.lockstep_reply_s:g} s of wall time (idle wait "
                    f"{pacer.idle_waits}); the idle clock runs on its own until the client "
                    f"says it has handled a state again",
                    file=sys.stderr,
                    flush=True,
                )
            self._lockstep_step(idle=kind is StepKind.IDLE)

    # ----------------------------------------------------------------- lifetime
    async def run(self, shutdown: asyncio.Event, on_ready: Callable[[str], None]) -> None:
        """Serve until `shutdown` is set; `on_ready` gets one line naming the bound addresses."""
        loop = asyncio.get_running_loop()
        host, port = parse_address(self._network.listen)
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _UdpProtocol(self._on_datagram), local_addr=(host, port)
        )
        self._udp = transport
        bound = transport.get_extra_info("sockname")
        ready = [f"udp {bound[0]}:{bound[1]}"]
        if self._network.tcp_listen is not None:
            tcp_host, tcp_port = await self._listen_tcp(*parse_address(self._network.tcp_listen))
            ready.append(f"tcp {tcp_host}:{tcp_port}")
        self._last_step_wall_s = loop.time()
        self._send(self._sim.start())
        on_ready(" ".join(ready))
        if self._clock.lockstep:
            self._pacer = LockstepPacer(
                self._clock.lockstep_fallback_s, self._clock.lockstep_reply_s, loop.time()
            )
            clock_task = asyncio.create_task(self._run_lockstep(self._pacer))
        else:
            clock_task = asyncio.create_task(self._run_realtime())
        try:
            await shutdown.wait()
        finally:
            if self._arrival is not None:
                self._arrival.cancel()
            clock_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await clock_task
            if self._tcp_server is not None:
                self._tcp_server.close()
            for writer in self._tcp_writers:
                writer.close()
            if self._tcp_tasks:
                # Closed connections end their readers; let them finish before the loop goes.
                await asyncio.wait(self._tcp_tasks, timeout=1.0)
            transport.close()
