"""A Dynamixel XM430 emulator (XM430-W210 by default, or XM430-W350) speaking Protocol 2.0 on a pseudo-terminal.

It is the simulated rig's servo: `DynamixelBus` (dynamixel-sdk) opens the pty's slave side exactly as it
opens a USB2Dynamixel adapter, so simulation and hardware run the same driver code. It models the firmware
where tests can see it: the receiver (re-synchronises on an unstuffed FF FF FD like a servo), the whole
published control table 0-147 with access rules (read-only items, EEPROM locked while torque is on,
published ranges, whole items only), ping (broadcast too) / read / write / reg write + action / factory
reset / reboot / sync read / sync write / bulk read / bulk write, broadcast writes, the status return
level, a velocity-based trapezoidal profile in real time (Profile Velocity, Profile Acceleration,
monotonic clock), position mode (Goal Position within the position limits, 0..4095) and extended position
mode (+-256 turns), the Moving flag, and faults: hardware errors (torque goes off for the bits in Shutdown,
the alert bit is set in every status packet), unplugging (no answers; by default also a power loss), a
vanishing adapter (the pty's master side closes) and latency. Indirect Address / Data are not modelled.

    python -m ct_capture.xm430_emulator [--model XM430-W210] [--id 1] [--baud-rate 57600] [--latency S]
        [--port-file F] [--link /tmp/ttyDXL] [--control SOCKET]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import sys
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from ct_capture.dynamixel import (
    ACCELERATION_UNIT_RPM2,
    ALERT_BIT,
    BAUD_RATES,
    CONTROL_TABLE_SIZE,
    EXTENDED_POSITION_LIMIT,
    FIELDS,
    TICKS_PER_TURN,
    VELOCITY_UNIT_RPM,
    XM430_CONTROL_TABLE,
    XM430_W210,
    Field,
    Xm430Model,
    control_table,
    xm430_model,
)

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
INST_PING, INST_READ, INST_WRITE, INST_REG_WRITE, INST_ACTION = 0x01, 0x02, 0x03, 0x04, 0x05
INST_FACTORY_RESET, INST_REBOOT, INST_STATUS, INST_SYNC_READ, INST_SYNC_WRITE = 0x06, 0x08, 0x55, 0x82, 0x83
INST_BULK_READ, INST_BULK_WRITE = 0x92, 0x93
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_DATA_RANGE = 0x01, 0x02, 0x03, 0x04
ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_ACCESS = 0x05, 0x06, 0x07
SUPPORTED_MODES = (3, 4)  # position, extended position
INFINITE_ACCELERATION = 1e7  # ticks/s^2 stand-in for Profile Acceleration 0
_TERMIOS_BAUD = {b: getattr(termios, f"B{b}") for b in BAUD_RATES if hasattr(termios, f"B{b}")}


def crc16(data: bytes) -> int:
    """CRC-16 of a Protocol 2.0 packet (polynomial 0x8005, initial 0, not reflected) as in the ROBOTIS spec."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Byte stuffing: after every FF FF FD in instruction/error/parameters insert an extra FD."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Undo byte stuffing: FF FF FD FD -> FF FF FD."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if body[i] == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF \
                and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # drop the stuffed FD
        i += 1
    return bytes(out)


def make_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete Protocol 2.0 packet: header, id, length, instruction, stuffed params, CRC (little endian)."""
    body = stuff(bytes([instruction]) + bytes(params))
    head = HEADER + bytes([servo_id]) + (len(body) + 2).to_bytes(2, "little")
    crc = crc16(head + body)
    return head + body + crc.to_bytes(2, "little")


def status_packet(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55) with the error byte first."""
    return make_packet(servo_id, INST_STATUS, bytes([error]) + bytes(params))


@dataclass(frozen=True)
class ParsedPacket:
    """One received packet, stuffing removed."""

    servo_id: int
    instruction: int
    params: bytes
    crc_ok: bool


def parse_packets(buffer: bytearray) -> list[ParsedPacket]:
    """Take every complete packet off the front of `buffer` (garbage before a header is dropped)."""
    packets: list[ParsedPacket] = []
    while True:
        start = buffer.find(HEADER)
        if start < 0:
            # keep a possible partial header at the end
            del buffer[:max(0, len(buffer) - 3)]
            return packets
        del buffer[:start]
        if len(buffer) < 7:
            return packets
        length = int.from_bytes(buffer[5:7], "little")
        if length < 3 or length > 1024:
            del buffer[:1]
            continue
        if len(buffer) < 7 + length:
            return packets
        raw = bytes(buffer[:7 + length])
        resync = _unstuffed_header(raw, 7, 7 + length - 2)
        if resync is not None:
            # FF FF FD not followed by the stuffing FD is a header to a receiver (e-Manual, "Processing
            # Order of Reception"): the packet so far is abandoned and reception starts over there.
            del buffer[:resync]
            continue
        del buffer[:7 + length]
        crc_ok = crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
        body = unstuff(raw[7:-2])
        packets.append(ParsedPacket(raw[4], body[0], body[1:], crc_ok))


def _unstuffed_header(raw: bytes, start: int, end: int) -> int | None:
    """Offset of the first FF FF FD in raw[start:end] that is not followed by a stuffing FD, if any."""
    i = start
    while i + 3 <= end:
        if raw[i] == 0xFF and raw[i + 1] == 0xFF and raw[i + 2] == 0xFD:
            if i + 3 < len(raw) and raw[i + 3] == 0xFD:
                i += 4  # stuffed: FF FF FD FD
                continue
            return i
        i += 1
    return None


def _plan(x0: float, v0: float, target: float, vmax: float, amax: float) -> list[tuple[float, float]]:
    """Time-optimal trapezoid from (x0, v0) to rest at target: list of (duration s, acceleration)."""
    d = target - x0
    if abs(d) < 1e-9 and abs(v0) < 1e-9:
        return []
    s = math.copysign(1.0, d) if abs(d) >= 1e-9 else -math.copysign(1.0, v0)
    u0 = v0 * s  # speed toward the target
    if u0 < 0 or u0 * u0 / (2 * amax) > abs(d) + 1e-9:
        # moving away, or cannot stop in time: brake to rest first, then plan from there
        t = abs(v0) / amax
        return [(t, -math.copysign(amax, v0))] + _plan(x0 + v0 * t / 2, 0.0, target, vmax, amax)
    dist = abs(d)
    if abs(vmax * vmax - u0 * u0) / (2 * amax) + vmax * vmax / (2 * amax) <= dist:
        peak = vmax
        cruise = (dist - abs(vmax * vmax - u0 * u0) / (2 * amax) - vmax * vmax / (2 * amax)) / vmax
    else:
        peak = math.sqrt(max(0.0, (2 * amax * dist + u0 * u0) / 2))
        cruise = 0.0
    return [(abs(peak - u0) / amax, s * math.copysign(amax, peak - u0)), (cruise, 0.0), (peak / amax, -s * amax)]


class _Profile:
    """A planned motion: piecewise-constant acceleration from a start time and state."""

    def __init__(self, t0: float, x0: float, v0: float, target: float, vmax: float, amax: float) -> None:
        self.t0, self.x0, self.v0, self.target = t0, x0, v0, target
        self.segments = [seg for seg in _plan(x0, v0, target, vmax, amax) if seg[0] > 0]
        self.duration = sum(seg[0] for seg in self.segments)

    def sample(self, t: float) -> tuple[float, float, bool]:
        """Position, velocity (ticks, ticks/s) at time t, and whether the profile is still running."""
        dt = t - self.t0
        if dt >= self.duration:
            return self.target, 0.0, False
        x, v = self.x0, self.v0
        for duration, a in self.segments:
            step = min(dt, duration)
            x += v * step + 0.5 * a * step * step
            v += a * step
            dt -= step
            if dt <= 0:
                break
        return x, v, True


@dataclass(frozen=True)
class EmulatorState:
    """A snapshot of the emulated servo for tests."""

    servo_id: int
    torque_enabled: bool
    operating_mode: int
    position: float  # ticks (Present Position frame, homing offset included), not rounded
    velocity: float  # ticks/s
    goal_position: int
    moving: bool
    hardware_error_status: int
    profile_velocity: int
    profile_acceleration: int
    plugged: bool
    packets_received: int
    packets_answered: int


class Xm430Emulator:
    """An XM430 (W210 by default, or W350) on the master side of a pty; the driver opens `port` (the slave)."""

    def __init__(self, servo_id: int = 1, baud_rate: int = 57600, initial_position: int = 0,
                 latency: float = 0.0, check_baud: bool = True, clock: Callable[[], float] = time.monotonic,
                 model: Xm430Model | int | str = XM430_W210) -> None:
        if baud_rate not in BAUD_RATES:
            raise ValueError(f"baud_rate {baud_rate} is not one the XM430 supports: {sorted(BAUD_RATES)}")
        self.model = model if isinstance(model, Xm430Model) else xm430_model(model)
        self._table: tuple[Field, ...] = control_table(self.model)
        self._registered: tuple[int, bytes] | None = None  # Reg Write waiting for Action
        self._clock = clock
        self._lock = threading.RLock()
        self._initial = dict(servo_id=servo_id, baud=BAUD_RATES[baud_rate])
        self.latency = latency
        self.check_baud = check_baud
        self._master: int | None = None
        self._slave: int | None = None
        self._pty_generation = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._plugged = True
        self._packets_received = 0
        self._packets_answered = 0
        self.port = ""
        self.link: Path | None = None  # a symlink kept pointing at the current pty (see `vanish`)
        self._mem = bytearray(CONTROL_TABLE_SIZE)
        self._power_on(initial_position=initial_position, keep_eeprom=False)

    # -- lifecycle --------------------------------------------------------------------------------------

    def start(self) -> str:
        """Open the pty, start answering in a thread; returns the port path for the driver."""
        if self._thread is not None:
            return self.port
        self._open_pty()
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="xm430-emulator", daemon=True)
        self._thread.start()
        return self.port

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo / line discipline until the driver configures the port
        self.port = os.ttyname(slave)
        self._master, self._slave = master, slave
        self._pty_generation += 1
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".new")
            if tmp.is_symlink():
                tmp.unlink()
            tmp.symlink_to(self.port)
            tmp.replace(self.link)  # atomic: a reader sees the old or the new pty, never no link

    def _close_pty(self) -> None:
        master, slave = self._master, self._slave
        self._master = self._slave = None
        for fd in (master, slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass

    def stop(self) -> None:
        """Stop answering and close the pty."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_pty()
        if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.port:
            self.link.unlink()

    def vanish(self) -> None:
        """The USB adapter disappears: close the pty's master side, as the kernel hangs up a removed tty.

        The driver's next flush or read fails with EIO (termios.error / SerialException), as with a real
        adapter. The servo loses power with it. `reappear()` plugs a new adapter in.
        """
        with self._lock:
            self._update()
            self._plugged = False
            self._power_lost = True
            self._torque_off()
            self._close_pty()
            self._pty_generation += 1
            if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.port:
                self.link.unlink()  # as udev removes /dev/serial/by-id/...: no link to a tty that is gone

    def reappear(self) -> str:
        """A new adapter (a new pty; `link` is re-pointed at it, like udev's /dev/serial/by-id) and power."""
        with self._lock:
            self._open_pty()
        self.replug()
        return self.port

    def __enter__(self) -> Xm430Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- fault injection --------------------------------------------------------------------------------

    def inject_hardware_error(self, bits: int) -> None:
        """Set Hardware Error Status bits (e.g. 0x20 overload); torque goes off if Shutdown has the bit."""
        with self._lock:
            self._update()
            self._set("hardware_error_status", self._get("hardware_error_status") | bits)
            if bits & self._get("shutdown"):
                self._torque_off()

    def unplug(self, power_loss: bool = True) -> None:
        """Stop answering; with `power_loss` the servo also loses power (stops, RAM reset on replug)."""
        with self._lock:
            self._update()
            self._plugged = False
            self._power_lost = power_loss
            if power_loss:
                self._torque_off()

    def replug(self) -> None:
        """Answer again; after a power loss the servo boots: torque off, RAM defaults, one-turn position."""
        with self._lock:
            if not self._plugged and self._power_lost:
                self._power_on(initial_position=int(round(self._x)), keep_eeprom=True)
            self._plugged = True

    def turn_by_hand(self, ticks: float) -> None:
        """Move the output shaft (only while torque is off, like turning the plate by hand)."""
        with self._lock:
            self._update()
            if self._get("torque_enable"):
                raise RuntimeError("the servo holds its position while torque is on")
            self._x += ticks
            self._update()

    def set_field(self, name: str, value: int) -> None:
        """Set a control-table field directly, bypassing access rules (tests: a different model, ...)."""
        with self._lock:
            self._set(name, value)

    @property
    def state(self) -> EmulatorState:
        """A snapshot of the servo, brought up to the current time."""
        with self._lock:
            self._update()
            return EmulatorState(
                servo_id=self._get("id"),
                torque_enabled=bool(self._get("torque_enable")),
                operating_mode=self._get("operating_mode"),
                position=self._x,
                velocity=self._v,
                goal_position=self._get("goal_position"),
                moving=self._profile is not None,
                hardware_error_status=self._get("hardware_error_status"),
                profile_velocity=self._get("profile_velocity"),
                profile_acceleration=self._get("profile_acceleration"),
                plugged=self._plugged,
                packets_received=self._packets_received,
                packets_answered=self._packets_answered,
            )

    # -- control table ----------------------------------------------------------------------------------

    def _get(self, name: str) -> int:
        f = FIELDS[name]
        return int.from_bytes(self._mem[f.address:f.address + f.size], "little", signed=f.signed)

    def _set(self, name: str, value: int) -> None:
        f = FIELDS[name]
        if f.signed:
            value = max(-(1 << (8 * f.size - 1)), min((1 << (8 * f.size - 1)) - 1, int(value)))
        else:
            value = int(value) % (1 << (8 * f.size))
        self._mem[f.address:f.address + f.size] = value.to_bytes(f.size, "little", signed=f.signed)

    def _power_on(self, initial_position: int, keep_eeprom: bool) -> None:
        """Boot: RAM to defaults (EEPROM kept unless first boot), position within one turn, no motion."""
        eeprom = bytes(self._mem[:64])
        self._mem = bytearray(CONTROL_TABLE_SIZE)
        for f in self._table:
            self._set(f.name, f.default)
        if keep_eeprom:
            self._mem[:64] = eeprom
        else:
            self._set("id", self._initial["servo_id"])
            self._set("baud_rate", self._initial["baud"])
        offset = self._get("homing_offset")
        self._x = float(offset + (initial_position - offset) % TICKS_PER_TURN)
        self._v = 0.0
        self._profile: _Profile | None = None
        self._power_lost = False
        self._registered = None
        self._boot_time = self._clock()
        self._set("goal_position", int(round(self._x)))
        self._update()

    def _update(self) -> None:
        """Advance the motion to now and refresh the present-value registers."""
        now = self._clock()
        if self._profile is not None:
            self._x, self._v, running = self._profile.sample(now)
            if not running:
                self._profile = None
        self._set("present_position", int(round(self._x)))
        self._set("present_velocity", int(round(self._v * 60.0 / TICKS_PER_TURN / VELOCITY_UNIT_RPM)))
        self._set("velocity_trajectory", self._get("present_velocity"))
        self._set("position_trajectory", self._get("present_position"))
        moving = self._profile is not None
        self._set("moving", 1 if moving else 0)
        # bit 0 "in position" only once a goal is held (with torque off it reads 0, as its factory value)
        in_position = bool(self._get("torque_enable")) and abs(self._get("goal_position") - self._x) <= 1.0
        self._set("moving_status", (1 if in_position else 0) | (2 if moving else 0))
        self._set("realtime_tick", int((now - self._boot_time) * 1000) % 32768)

    def _torque_off(self) -> None:
        self._set("torque_enable", 0)
        self._profile = None
        self._v = 0.0
        self._update()

    def _wrap_to_one_turn(self) -> None:
        offset = self._get("homing_offset")
        self._x = offset + (self._x - offset) % TICKS_PER_TURN

    def _start_motion(self, goal: int) -> None:
        """Plan a trapezoid from the present state to `goal` with the current profile."""
        limit = self._get("velocity_limit")
        pv = self._get("profile_velocity")
        pv = limit if pv == 0 or pv > limit else pv
        vmax = max(1e-6, pv * VELOCITY_UNIT_RPM * TICKS_PER_TURN / 60.0)
        pa = self._get("profile_acceleration")
        amax = INFINITE_ACCELERATION if pa == 0 else pa * ACCELERATION_UNIT_RPM2 * TICKS_PER_TURN / 3600.0
        self._profile = _Profile(self._clock(), self._x, self._v, float(goal), vmax, amax)
        self._update()

    def _write(self, address: int, data: bytes) -> int:
        """Apply a write; returns the status error number (0 = accepted)."""
        end = address + len(data)
        if not data or address < 0 or end > CONTROL_TABLE_SIZE:
            return ERR_ACCESS
        touched = [f for f in XM430_CONTROL_TABLE if f.address < end and address < f.address + f.size]
        covered = sum(min(end, f.address + f.size) - max(address, f.address) for f in touched)
        if covered != len(data):
            return ERR_ACCESS  # reserved addresses
        if any(f.address < address or f.address + f.size > end for f in touched):
            return ERR_DATA_LENGTH  # part of an item (e.g. 2 bytes of a 4-byte item)
        torque_on = bool(self._get("torque_enable"))
        for f in touched:
            if not f.writable or (f.eeprom and torque_on):
                return ERR_ACCESS  # read-only, or EEPROM locked while torque is on
        new = bytearray(self._mem)
        new[address:end] = data

        def value(name: str) -> int:
            f = FIELDS[name]
            return int.from_bytes(new[f.address:f.address + f.size], "little", signed=f.signed)

        names = {f.name for f in touched}
        for f in touched:
            if f.range is not None and not f.range[0] <= value(f.name) <= f.range[1]:
                return ERR_DATA_RANGE  # outside the published Range
        mode = value("operating_mode")
        if "operating_mode" in names and mode not in SUPPORTED_MODES:
            return ERR_DATA_RANGE
        if "torque_enable" in names and value("torque_enable") == 1 and self._get("hardware_error_status"):
            return ERR_RESULT_FAIL  # torque stays off until a reboot clears the error
        if "goal_position" in names:
            goal = value("goal_position")
            lo, hi = ((value("min_position_limit"), value("max_position_limit")) if mode == 3
                      else (-EXTENDED_POSITION_LIMIT, EXTENDED_POSITION_LIMIT))
            if not lo <= goal <= hi:
                return ERR_DATA_LIMIT

        old_offset = self._get("homing_offset")
        old_mode = self._get("operating_mode")
        self._mem[address:end] = data
        # side effects, in the order the firmware would apply them
        if "homing_offset" in names:
            self._x += self._get("homing_offset") - old_offset
        if "operating_mode" in names and mode != old_mode:
            if mode == 3:
                self._wrap_to_one_turn()
            self._set("goal_position", int(round(self._x)))
        if "torque_enable" in names:
            if self._get("torque_enable") and not torque_on:
                if mode == 3:
                    self._wrap_to_one_turn()
                self._set("goal_position", int(round(self._x)))  # no jump when torque comes on
            elif not self._get("torque_enable"):
                self._torque_off()
        if "goal_position" in names and self._get("torque_enable"):
            self._start_motion(self._get("goal_position"))
        self._update()
        return 0

    # -- protocol ---------------------------------------------------------------------------------------

    def _error_byte(self, number: int) -> int:
        return number | (ALERT_BIT if self._get("hardware_error_status") else 0)

    def handle(self, packet: ParsedPacket) -> bytes:
        """The bytes the servo sends back for one instruction packet (b"" for none)."""
        with self._lock:
            self._update()
            my_id = self._get("id")
            broadcast = packet.servo_id == BROADCAST_ID
            if packet.servo_id != my_id and not broadcast:
                return b""
            if not packet.crc_ok:
                return status_packet(my_id, self._error_byte(ERR_CRC)) if not broadcast else b""
            inst, p = packet.instruction, packet.params
            level = self._get("status_return_level")  # 0: ping only, 1: ping and read, 2: all

            def reply(error: int, params: bytes = b"", servo_id: int | None = None) -> bytes:
                if broadcast or level == 0 or (level == 1 and inst != INST_READ):
                    return b""
                return status_packet(my_id if servo_id is None else servo_id, self._error_byte(error), params)

            if inst == INST_PING:  # always answered, broadcast included (one servo: no slot delay)
                model = self._get("model_number").to_bytes(2, "little")
                return status_packet(my_id, self._error_byte(0), model + bytes([self._get("firmware_version")]))
            if inst == INST_SYNC_READ:
                if len(p) < 5 or not broadcast:
                    return b""
                address, length = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
                if my_id not in p[4:] or address + length > CONTROL_TABLE_SIZE:
                    return b""
                return status_packet(my_id, self._error_byte(0), bytes(self._mem[address:address + length]))
            if inst == INST_SYNC_WRITE:
                if len(p) < 4 or not broadcast:
                    return b""
                address, length = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
                for i in range(4, len(p) - length, length + 1):
                    if p[i] == my_id:
                        self._write(address, p[i + 1:i + 1 + length])
                return b""  # sync write has no status packet
            if inst == INST_BULK_READ:
                if not broadcast:
                    return b""
                for i in range(0, len(p) - 4, 5):
                    if p[i] == my_id:
                        address = int.from_bytes(p[i + 1:i + 3], "little")
                        length = int.from_bytes(p[i + 3:i + 5], "little")
                        if length == 0 or address + length > CONTROL_TABLE_SIZE:
                            return status_packet(my_id, self._error_byte(ERR_ACCESS))
                        return status_packet(my_id, self._error_byte(0), bytes(self._mem[address:address + length]))
                return b""
            if inst == INST_BULK_WRITE:
                if not broadcast:
                    return b""
                i = 0
                while i + 5 <= len(p):
                    length = int.from_bytes(p[i + 3:i + 5], "little")
                    if p[i] == my_id:
                        self._write(int.from_bytes(p[i + 1:i + 3], "little"), p[i + 5:i + 5 + length])
                    i += 5 + length
                return b""  # bulk write has no status packet
            if inst == INST_READ:
                if broadcast:
                    return b""
                if len(p) != 4:
                    return reply(ERR_DATA_LENGTH)
                address, length = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
                if length == 0 or address + length > CONTROL_TABLE_SIZE:
                    return reply(ERR_ACCESS)
                return reply(0, bytes(self._mem[address:address + length]))
            if inst == INST_WRITE:
                if len(p) < 3:
                    return reply(ERR_DATA_LENGTH)
                err = self._write(int.from_bytes(p[0:2], "little"), p[2:])
                return reply(err, servo_id=self._get("id") if err == 0 else my_id)
            if inst == INST_REG_WRITE:
                if len(p) < 3:
                    return reply(ERR_DATA_LENGTH)
                self._registered = (int.from_bytes(p[0:2], "little"), bytes(p[2:]))
                self._set("registered_instruction", 1)
                return reply(0)
            if inst == INST_ACTION:
                if self._registered is None:
                    return reply(ERR_INSTRUCTION)  # "Action has been used without Reg Write"
                address, data = self._registered
                self._registered = None
                self._set("registered_instruction", 0)
                return reply(self._write(address, data))
            if inst == INST_FACTORY_RESET:
                option = p[0] if len(p) == 1 else None
                if option not in (0xFF, 0x01, 0x02):
                    return reply(ERR_DATA_RANGE if len(p) == 1 else ERR_DATA_LENGTH)
                if broadcast and option == 0xFF:
                    return b""  # not executed (X series firmware 42+)
                answer = reply(0)
                keep = {0x01: ("id",), 0x02: ("id", "baud_rate")}.get(option, ())
                kept = {name: self._get(name) for name in keep}
                self._power_on(initial_position=int(round(self._x)), keep_eeprom=False)
                self._set("id", kept.get("id", 1))
                self._set("baud_rate", kept.get("baud_rate", 1))
                return answer
            if inst == INST_REBOOT:
                answer = reply(0)
                self._power_on(initial_position=int(round(self._x)), keep_eeprom=True)
                return answer
            return reply(ERR_INSTRUCTION)

    def _baud_matches(self) -> bool:
        if not self.check_baud or self._slave is None:
            return True
        try:
            speed = termios.tcgetattr(self._slave)[4]
        except termios.error:
            return True
        wanted = [b for b, code in BAUD_RATES.items() if code == self._get("baud_rate")]
        return bool(wanted) and _TERMIOS_BAUD.get(wanted[0]) == speed

    def _serve(self) -> None:
        buffer = bytearray()
        master, generation = None, -1
        while not self._stop.is_set():
            if self._pty_generation != generation:  # a new pty after vanish/reappear: drop the old bytes
                generation, master = self._pty_generation, self._master
                buffer.clear()
            if master is None:
                time.sleep(0.01)
                continue
            try:
                ready, _, _ = select.select([master], [], [], 0.05)
                if not ready:
                    continue
                chunk = os.read(master, 4096)
            except (OSError, ValueError):
                # EIO: no process has the slave open right now; EBADF: the pty was just closed (vanish)
                time.sleep(0.01)
                continue
            if not self._plugged or not self._baud_matches():
                buffer.clear()  # unplugged, or bytes at the wrong baud rate: nothing usable arrives
                continue
            buffer.extend(chunk)
            for packet in parse_packets(buffer):
                self._packets_received += 1
                reply = self.handle(packet)
                if reply and self._plugged:
                    if self.latency > 0:
                        time.sleep(self.latency)
                    if generation != self._pty_generation:
                        break  # the adapter went while we waited: its fd number may be a new pty's now
                    try:
                        os.write(master, reply)
                        self._packets_answered += 1
                    except OSError:
                        pass


class EmulatorControl:
    """Client of a standalone emulator's control socket (`--control PATH`): the `Xm430Emulator` fault and
    state methods, across processes (tests keep the emulator out of their own process and GIL)."""

    def __init__(self, path: str | Path, port: str = "", timeout: float = 5.0) -> None:
        self.path = str(path)
        self.port = port
        self.timeout = timeout

    def command(self, *words: object) -> dict:
        """Send one command line; returns the JSON answer, RuntimeError if the emulator refused it."""
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(self.timeout)
            sock.connect(self.path)
            sock.sendall((" ".join(str(w) for w in words) + "\n").encode())
            data = b""
            while not data.endswith(b"\n"):
                chunk = sock.recv(65536)
                if not chunk:
                    break
                data += chunk
        answer = json.loads(data)
        if not answer.get("ok"):
            raise RuntimeError(f"emulator refused {' '.join(map(str, words))!r}: {answer.get('error')}")
        return answer

    @property
    def state(self) -> EmulatorState:
        """The emulated servo's `EmulatorState`."""
        return EmulatorState(**self.command("state")["state"])

    def unplug(self, power_loss: bool = True) -> None:
        """See `Xm430Emulator.unplug`."""
        self.command("unplug", int(power_loss))

    def replug(self) -> None:
        """See `Xm430Emulator.replug`."""
        self.command("replug")

    def vanish(self) -> None:
        """See `Xm430Emulator.vanish` (the pty's master side is closed)."""
        self.command("vanish")

    def reappear(self) -> str:
        """See `Xm430Emulator.reappear`; returns the new pty."""
        return self.command("reappear")["port"]

    def inject_hardware_error(self, bits: int) -> None:
        """See `Xm430Emulator.inject_hardware_error`."""
        self.command("hardware_error", bits)

    def set_latency(self, seconds: float) -> None:
        """Extra delay before each answer, seconds."""
        self.command("latency", seconds)

    def set_field(self, name: str, value: int) -> None:
        """See `Xm430Emulator.set_field`."""
        self.command("set", name, value)


def _serve_control(emulator: Xm430Emulator, server: socket.socket, stop: threading.Event) -> None:
    """Answer control commands, one line in, one JSON line out, until `stop`."""
    # Each command takes its words as strings and answers fields to add to the JSON reply (or None).
    commands: dict[str, Callable[..., dict[str, object] | None]] = {
        "state": lambda: {"state": asdict(emulator.state)},
        "unplug": lambda power_loss="1": emulator.unplug(power_loss=bool(int(power_loss))),
        "replug": emulator.replug,
        "vanish": emulator.vanish,
        "reappear": lambda: {"port": emulator.reappear()},
        "hardware_error": lambda bits: emulator.inject_hardware_error(int(bits, 0)),
        "latency": lambda seconds: setattr(emulator, "latency", float(seconds)),
        "set": lambda name, value: emulator.set_field(name, int(value, 0)),
        "turn_by_hand": lambda ticks: emulator.turn_by_hand(float(ticks)),
    }
    server.settimeout(0.2)
    while not stop.is_set():
        try:
            conn, _ = server.accept()
        except TimeoutError:
            continue
        except OSError:
            return
        with conn:
            try:
                conn.settimeout(5.0)
                line = b""
                while not line.endswith(b"\n"):
                    chunk = conn.recv(4096)
                    if not chunk:
                        break
                    line += chunk
                words = line.decode().split()
                if not words or words[0] not in commands:
                    raise ValueError(f"unknown command {line.decode().strip()!r}; one of {sorted(commands)}")
                answer = commands[words[0]](*words[1:]) or {}
                answer = {"ok": True, **answer}
            except Exception as exc:  # noqa: BLE001 - the client gets the error, the emulator keeps serving
                answer = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            try:
                conn.sendall((json.dumps(answer) + "\n").encode())
            except OSError:
                pass


def main(argv: list[str] | None = None) -> int:
    """Run one emulator until SIGINT/SIGTERM; prints the port path."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--id", type=int, default=1, help="servo id (default 1)")
    parser.add_argument("--baud-rate", type=int, default=57600, help="servo baud rate (default 57600)")
    parser.add_argument("--model", default=XM430_W210.name,
                        help="XM430-W210 (1030, default) or XM430-W350 (1020); 'W350' or the number work too")
    parser.add_argument("--initial-position", type=int, default=0, help="position at power on, ticks")
    parser.add_argument("--latency", type=float, default=0.0, help="extra delay before each answer, seconds")
    parser.add_argument("--port-file", type=Path, help="also write the port path to this file")
    parser.add_argument("--link", type=Path, help="also make this symlink to the port (e.g. /tmp/ttyDXL); "
                                                 "kept pointing at the new pty after a vanish/reappear")
    parser.add_argument("--control", type=Path, help="serve control commands on this Unix socket "
                                                     "(state, unplug, replug, vanish, reappear, hardware_error, "
                                                     "latency, set, turn_by_hand)")
    args = parser.parse_args(argv)
    try:
        emulator = Xm430Emulator(servo_id=args.id, baud_rate=args.baud_rate, initial_position=args.initial_position,
                                 latency=args.latency, model=args.model)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.link:
        if args.link.exists() and not args.link.is_symlink():
            print(f"error: --link {args.link} exists and is not a symlink; not replacing it", file=sys.stderr)
            return 2
        if args.link.is_symlink():
            args.link.unlink()  # a stale link from an earlier run; never replace a real file
        emulator.link = args.link
    port = emulator.start()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    server = None
    try:
        if args.control:
            if args.control.is_socket():
                args.control.unlink()
            server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            server.bind(str(args.control))
            server.listen(4)
            threading.Thread(target=_serve_control, args=(emulator, server, stop), daemon=True,
                             name="xm430-control").start()
        if args.port_file:
            tmp = args.port_file.with_suffix(args.port_file.suffix + ".tmp")
            tmp.write_text(port + "\n")
            tmp.replace(args.port_file)
        print(f"XM430 emulator ({emulator.model.name}, id {args.id}, {args.baud_rate} baud) on {port}"
              + (f" -> {args.link}" if args.link else "")
              + (f", control {args.control}" if args.control else ""), flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        emulator.stop()
        if server is not None:
            server.close()
            if args.control.is_socket():
                args.control.unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
