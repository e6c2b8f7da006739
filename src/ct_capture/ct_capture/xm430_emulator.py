"""A Dynamixel XM430-W210 emulator speaking Protocol 2.0 on a pseudo-terminal.

It is the simulated rig's servo: `DynamixelBus` (dynamixel-sdk) opens the pty's slave side exactly as it
opens a USB2Dynamixel adapter, so simulation and hardware run the same driver code. It models the control
table (EEPROM locked while torque is on), ping / read / write / sync read / sync write / reboot, a
velocity-based trapezoidal profile in real time (Profile Velocity, Profile Acceleration, monotonic clock),
position mode (Goal Position within the position limits, 0..4095) and extended position mode (+-256
turns), the Moving flag, and faults: hardware errors (torque goes off for the bits in Shutdown, the alert
bit is set in every status packet), unplugging (no answers; by default also a power loss) and latency.

    python -m ct_capture.xm430_emulator [--id 1] [--baud-rate 57600] [--port-file F] [--link /tmp/ttyDXL]
"""
from __future__ import annotations

import argparse
import math
import os
import select
import signal
import termios
import threading
import time
import tty
from dataclasses import dataclass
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
)

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
INST_PING, INST_READ, INST_WRITE, INST_REBOOT = 0x01, 0x02, 0x03, 0x08
INST_STATUS, INST_SYNC_READ, INST_SYNC_WRITE = 0x55, 0x82, 0x83
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_DATA_RANGE = 0x01, 0x02, 0x03, 0x04
ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_ACCESS = 0x05, 0x06, 0x07
SUPPORTED_MODES = (3, 4)  # position, extended position
HOMING_OFFSET_LIMIT = 1_044_479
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
    packets = []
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
        del buffer[:7 + length]
        crc_ok = crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
        body = unstuff(raw[7:-2])
        packets.append(ParsedPacket(raw[4], body[0], body[1:], crc_ok))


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
    """An XM430-W210 on the master side of a pty; the driver opens `port` (the slave side)."""

    def __init__(self, servo_id: int = 1, baud_rate: int = 57600, initial_position: int = 0,
                 latency: float = 0.0, check_baud: bool = True, clock=time.monotonic) -> None:
        if baud_rate not in BAUD_RATES:
            raise ValueError(f"baud_rate {baud_rate} is not one the XM430 supports: {sorted(BAUD_RATES)}")
        self._clock = clock
        self._lock = threading.RLock()
        self._initial = dict(servo_id=servo_id, baud=BAUD_RATES[baud_rate])
        self.latency = latency
        self.check_baud = check_baud
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._plugged = True
        self._packets_received = 0
        self._packets_answered = 0
        self.port = ""
        self._mem = bytearray(CONTROL_TABLE_SIZE)
        self._power_on(initial_position=initial_position, keep_eeprom=False)

    # -- lifecycle --------------------------------------------------------------------------------------

    def start(self) -> str:
        """Open the pty, start answering in a thread; returns the port path for the driver."""
        if self._thread is not None:
            return self.port
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo / line discipline until the driver configures the port
        self.port = os.ttyname(self._slave)
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="xm430-emulator", daemon=True)
        self._thread.start()
        return self.port

    def stop(self) -> None:
        """Stop answering and close the pty."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def __enter__(self) -> "Xm430Emulator":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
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
        for f in XM430_CONTROL_TABLE:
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
        in_position = abs(self._get("goal_position") - self._x) <= 1.0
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
        mode = value("operating_mode")
        if "operating_mode" in names and mode not in SUPPORTED_MODES:
            return ERR_DATA_RANGE
        if "torque_enable" in names:
            if value("torque_enable") not in (0, 1):
                return ERR_DATA_RANGE
            if value("torque_enable") == 1 and self._get("hardware_error_status"):
                return ERR_RESULT_FAIL  # torque stays off until a reboot clears the error
        if "id" in names and value("id") > 252:
            return ERR_DATA_RANGE
        if "baud_rate" in names and value("baud_rate") not in BAUD_RATES.values():
            return ERR_DATA_RANGE
        if "homing_offset" in names and abs(value("homing_offset")) > HOMING_OFFSET_LIMIT:
            return ERR_DATA_LIMIT
        for name in ("profile_velocity", "profile_acceleration"):
            if name in names and value(name) > 32767:
                return ERR_DATA_LIMIT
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
            if packet.servo_id not in (my_id, BROADCAST_ID):
                return b""
            if not packet.crc_ok:
                return status_packet(my_id, self._error_byte(ERR_CRC)) if packet.servo_id == my_id else b""
            inst, p = packet.instruction, packet.params
            if inst == INST_PING:
                model = self._get("model_number").to_bytes(2, "little")
                return status_packet(my_id, self._error_byte(0), model + bytes([self._get("firmware_version")]))
            if inst == INST_SYNC_READ:
                if len(p) < 5:
                    return b""
                address, length = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
                if my_id not in p[4:] or address + length > CONTROL_TABLE_SIZE:
                    return b""
                return status_packet(my_id, self._error_byte(0), bytes(self._mem[address:address + length]))
            if inst == INST_SYNC_WRITE:
                if len(p) < 4:
                    return b""
                address, length = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
                for i in range(4, len(p) - length, length + 1):
                    if p[i] == my_id:
                        self._write(address, p[i + 1:i + 1 + length])
                return b""  # sync write has no status packet
            if packet.servo_id == BROADCAST_ID:
                return b""  # other instructions do not answer broadcasts
            if inst == INST_READ:
                if len(p) != 4:
                    return status_packet(my_id, self._error_byte(ERR_DATA_LENGTH))
                address, length = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
                if length == 0 or address + length > CONTROL_TABLE_SIZE:
                    return status_packet(my_id, self._error_byte(ERR_ACCESS))
                return status_packet(my_id, self._error_byte(0), bytes(self._mem[address:address + length]))
            if inst == INST_WRITE:
                if len(p) < 3:
                    return status_packet(my_id, self._error_byte(ERR_DATA_LENGTH))
                err = self._write(int.from_bytes(p[0:2], "little"), p[2:])
                return status_packet(self._get("id") if err == 0 else my_id, self._error_byte(err))
            if inst == INST_REBOOT:
                reply = status_packet(my_id, self._error_byte(0))
                self._power_on(initial_position=int(round(self._x)), keep_eeprom=True)
                return reply
            return status_packet(my_id, self._error_byte(ERR_INSTRUCTION))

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
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:
                # EIO: no process has the slave open right now; wait for the next one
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
                    try:
                        os.write(self._master, reply)
                        self._packets_answered += 1
                    except OSError:
                        pass


def main(argv: list[str] | None = None) -> int:
    """Run one emulator until SIGINT/SIGTERM; prints the port path."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--id", type=int, default=1, help="servo id (default 1)")
    parser.add_argument("--baud-rate", type=int, default=57600, help="servo baud rate (default 57600)")
    parser.add_argument("--initial-position", type=int, default=0, help="position at power on, ticks")
    parser.add_argument("--latency", type=float, default=0.0, help="extra delay before each answer, seconds")
    parser.add_argument("--port-file", type=Path, help="also write the port path to this file")
    parser.add_argument("--link", type=Path, help="also make this symlink to the port (e.g. /tmp/ttyDXL)")
    args = parser.parse_args(argv)
    emulator = Xm430Emulator(servo_id=args.id, baud_rate=args.baud_rate, initial_position=args.initial_position,
                             latency=args.latency)
    port = emulator.start()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        if args.link:
            if args.link.is_symlink():
                args.link.unlink()  # a stale link from an earlier run; never replace a real file
            args.link.symlink_to(port)
        if args.port_file:
            tmp = args.port_file.with_suffix(args.port_file.suffix + ".tmp")
            tmp.write_text(port + "\n")
            tmp.replace(args.port_file)
        print(f"XM430 emulator (id {args.id}, {args.baud_rate} baud) on {port}"
              + (f" -> {args.link}" if args.link else ""), flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        emulator.stop()
        if args.link and args.link.is_symlink() and os.readlink(args.link) == port:
            args.link.unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
