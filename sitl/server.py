"""The simulator core and its asyncio shell.

`Simulator` is the vehicle without I/O: the ArduSub emulation decides the servo outputs, the
T200 curve turns the pulses on the wired outputs into thruster forces, the truth plant moves,
the sensors report, and each step is written to the truth log. It runs on simulated time only.

`SitlServer` is the thin shell: a UDP endpoint (and optionally a TCP server) speaking MAVLink 2
with pymavlink's codec as system 1 / component 1, the set of peers it sends to (every address
that sent to it, plus the configured `out` peers), and the clock: real time at `speed` x, or
lockstep, where each RC_CHANNELS_OVERRIDE from the GCS system id advances one step and a
wall-clock fallback takes a step when none came within a step of wall time.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import struct
from collections.abc import Callable
from typing import Final

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from rov_companion.thrusters import ThrustCurve
from sitl.autopilot import COMPONENT_ID, SYSTEM_ID, ArduSubAutopilot
from sitl.config import SitlConfig, parse_address
from sitl.dynamics import TruthPlant, TruthState
from sitl.sensors import Sensors
from sitl.truthlog import TruthLogWriter, TruthRow

_MAX_LEARNED_PEERS: Final = 32
_TCP_WRITE_BUFFER_LIMIT: Final = 1 << 20


class Simulator:
    """Autopilot emulation + thrusters + truth plant + sensors, stepped in simulated time."""

    def __init__(self, config: SitlConfig, truth_log: TruthLogWriter | None = None) -> None:
        world = config.world
        eta0 = np.array([*world.initial_pos_ned_m, world.initial_yaw_rad], dtype=float)
        self._plant = TruthPlant(world.truth_params(), eta0, seed=config.seed)
        self._sensors = Sensors(
            config.sensors,
            np.random.default_rng([config.seed, 1]),
            depth_m=world.depth_m,
            roll_rad=world.roll_rad,
            pitch_rad=world.pitch_rad,
        )
        self._curve = ThrustCurve.t200_16v()
        self._wiring = config.thrusters
        self._n_thrusters = len(world.vehicle.thruster_angles_rad)
        self._log = truth_log
        self._time_us = 0
        self.autopilot = ArduSubAutopilot(
            config.autopilot, self._sensors.measure(self._plant.state()), now_us=0
        )

    @property
    def time_us(self) -> int:
        """Simulated time since the simulator started [us] (continuous across reboots)."""
        return self._time_us

    def truth(self) -> TruthState:
        """The true state now (what the truth log records)."""
        return self._plant.state()

    def start(self) -> list[Message]:
        """The first messages (boot banner, first telemetry); logs the initial state."""
        state = self._plant.state()
        out = self.autopilot.start()
        out += self.autopilot.update(self._time_us, self._sensors.measure(state))
        self._write_log(state, self.autopilot.servo_outputs_us(self._time_us))
        return out

    def receive(self, msg: Message, mavlink2: bool, now_us: int | None = None) -> list[Message]:
        """Hand one decoded message to the autopilot at `now_us` (default: the present step)."""
        t = self._time_us if now_us is None else max(self._time_us, now_us)
        return self.autopilot.receive(msg, t, mavlink2)

    def thrust_from_outputs(self, outputs_us: tuple[int, ...]) -> NDArray[np.float64]:
        """Force of each of the paper's thrusters [N] for the servo pulses [us]; 0 us -> 0 N."""
        thrust = np.zeros(self._n_thrusters)
        for w in self._wiring:
            pwm = outputs_us[w.output - 1]
            if pwm > 0:
                thrust[w.paper_thruster - 1] = w.direction * float(self._curve.thrust_n(pwm))
        return thrust

    def step(self, dt_s: float) -> list[Message]:
        """Advance by `dt_s` with the outputs held as they are now; returns the telemetry due."""
        outputs = self.autopilot.servo_outputs_us(self._time_us)
        state = self._plant.step(self.thrust_from_outputs(outputs), dt_s)
        self._time_us += round(dt_s * 1e6)
        out = self.autopilot.update(self._time_us, self._sensors.measure(state))
        self._write_log(state, outputs)
        return out

    def _write_log(self, state: TruthState, outputs_us: tuple[int, ...]) -> None:
        if self._log is None:
            return
        ap = self.autopilot
        self._log.write(
            TruthRow(
                state=dataclasses.replace(state, time_s=self._time_us / 1e6),
                time_boot_ms=-1 if ap.rebooting else ap.time_boot_ms(self._time_us),
                servo_us=outputs_us,
                armed=ap.armed,
                mode=ap.mode,
            )
        )


def new_parser() -> mavlink.MAVLink:
    """A MAVLink 2 (and 1) parser that skips bad bytes instead of raising."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


def parse(parser: mavlink.MAVLink, data: bytes) -> list[tuple[Message, bool]] | None:
    """The messages `parser` completes with `data`, each with whether it was MAVLink 2 framed;
    None if the parser choked (its state is then unusable)."""
    try:
        messages = parser.parse_buffer(data) or []
    except (mavlink.MAVError, struct.error, ValueError, IndexError):
        return None
    return [
        (m, m.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2)
        for m in messages
        if m.get_type() != "BAD_DATA"
    ]


def decode_datagram(data: bytes) -> list[tuple[Message, bool]]:
    """The MAVLink messages in one datagram, each with whether it was MAVLink 2 framed.

    A fresh parser per datagram: a datagram is a whole number of frames, so garbage in one
    cannot swallow the frames of the next. Malformed input yields nothing, never an error.
    """
    return parse(new_parser(), data) or []


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple[str, int]], None]) -> None:
        self._on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP "port unreachable" from a peer that is not listening (yet): keep serving.
        pass


class SitlServer:
    """MAVLink over UDP/TCP around a `Simulator`, with the real-time or lockstep clock."""

    def __init__(self, sim: Simulator, config: SitlConfig) -> None:
        self._sim = sim
        self._clock = config.clock
        self._network = config.network
        self._packer = mavlink.MAVLink(self, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self._fixed_peers = [parse_address(a) for a in config.network.out]
        self._learned_peers: dict[tuple[str, int], None] = {}
        self._tcp_writers: list[asyncio.StreamWriter] = []
        self._tcp_tasks: set[asyncio.Task[None]] = set()
        self._udp: asyncio.DatagramTransport | None = None
        self._commanded = asyncio.Event()
        self._last_step_wall_s = 0.0

    # ----------------------------------------------------------------- sending
    def write(self, frame: bytes) -> None:
        """Send one packed frame to every peer (the packer's file interface)."""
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
        for msg in messages:
            self._packer.send(msg)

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

    def _handle(self, messages: list[tuple[Message, bool]]) -> None:
        for msg, mavlink2 in messages:
            self._send(self._sim.receive(msg, mavlink2, self._now_us()))
            if (
                self._clock.lockstep
                and msg.get_type() == "RC_CHANNELS_OVERRIDE"
                and msg.get_srcSystem() == self._sim.autopilot.gcs_sysid
            ):
                self._step(self._clock.lockstep_step_s)
                self._commanded.set()

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        peer = (addr[0], addr[1])
        if peer not in self._fixed_peers:
            self._learned_peers.pop(peer, None)
            self._learned_peers[peer] = None
            while len(self._learned_peers) > _MAX_LEARNED_PEERS:
                del self._learned_peers[next(iter(self._learned_peers))]
        self._handle(decode_datagram(data))

    async def _on_tcp_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        parser = new_parser()
        self._tcp_writers.append(writer)
        task = asyncio.current_task()
        if task is not None:
            self._tcp_tasks.add(task)
        try:
            while data := await reader.read(4096):
                messages = parse(parser, data)
                if messages is None:
                    parser = new_parser()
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

    # ----------------------------------------------------------------- clock
    def _step(self, dt_s: float) -> None:
        self._last_step_wall_s = asyncio.get_running_loop().time()
        self._send(self._sim.step(dt_s))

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

    async def _run_lockstep(self) -> None:
        fallback_s = self._clock.lockstep_step_s / self._clock.speed
        while True:
            self._commanded.clear()
            try:
                await asyncio.wait_for(self._commanded.wait(), timeout=fallback_s)
            except TimeoutError:
                self._step(self._clock.lockstep_step_s)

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
        tcp_server: asyncio.Server | None = None
        if self._network.tcp_listen is not None:
            tcp_host, tcp_port = parse_address(self._network.tcp_listen)
            tcp_server = await asyncio.start_server(self._on_tcp_client, tcp_host, tcp_port)
            tcp_bound = tcp_server.sockets[0].getsockname()
            ready.append(f"tcp {tcp_bound[0]}:{tcp_bound[1]}")
        self._last_step_wall_s = loop.time()
        self._send(self._sim.start())
        on_ready(" ".join(ready))
        clock = self._run_lockstep() if self._clock.lockstep else self._run_realtime()
        clock_task = asyncio.create_task(clock)
        try:
            await shutdown.wait()
        finally:
            clock_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await clock_task
            if tcp_server is not None:
                tcp_server.close()
            for writer in self._tcp_writers:
                writer.close()
            if self._tcp_tasks:
                # Closed connections end their readers; let them finish before the loop goes.
                await asyncio.wait(self._tcp_tasks, timeout=1.0)
            transport.close()
