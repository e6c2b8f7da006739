"""Dynamixel XM430 driver: a small bus interface, its dynamixel-sdk (Protocol 2.0) implementation, and
named XM430 registers.

The real servo and the simulated rig use the same code: in simulation the XM430 emulator
(`ct_capture.xm430_emulator`) answers on a pseudo-terminal that `DynamixelBus` opens like a USB adapter.
"""
from __future__ import annotations

import termios
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol, TypeVar

# -- XM430 facts (ROBOTIS e-Manual control tables of the XM430-W210 and XM430-W350; sources: docs/turntable.md)

TICKS_PER_TURN = 4096  # 0.088 deg per tick (both models)
VELOCITY_UNIT_RPM = 0.229  # Profile Velocity / Present Velocity / Velocity Limit unit (both models)
ACCELERATION_UNIT_RPM2 = 214.577  # Profile Acceleration unit, rev/min^2 (both models)
EXTENDED_POSITION_LIMIT = 1_048_575  # Goal Position range in extended position mode: +-256 turns
OPERATING_MODES = {"position": 3, "extended_position": 4}
BAUD_RATES = {9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5, 4_000_000: 6}
HARDWARE_ERROR_BITS = {
    0: "input voltage error",
    2: "overheating error",
    3: "motor encoder error",
    4: "electrical shock error",
    5: "overload error",
}
ALERT_BIT = 0x80  # set in every status packet's error byte while Hardware Error Status is not 0


@dataclass(frozen=True)
class Xm430Model:
    """One XM430 variant as its e-Manual page gives it: model number, factory Velocity Limit, gearing."""

    name: str
    model_number: int
    velocity_limit: int  # Velocity Limit (44) factory value, 0.229 rev/min units
    gear_ratio: float
    no_load_speed_rpm: float  # at 12.0 V
    velocity_unit_rpm: float = VELOCITY_UNIT_RPM
    acceleration_unit_rpm2: float = ACCELERATION_UNIT_RPM2
    ticks_per_turn: int = TICKS_PER_TURN


XM430_MODELS: dict[int, Xm430Model] = {
    m.model_number: m for m in (
        Xm430Model("XM430-W210", 1030, velocity_limit=330, gear_ratio=212.6, no_load_speed_rpm=77.0),
        Xm430Model("XM430-W350", 1020, velocity_limit=200, gear_ratio=353.5, no_load_speed_rpm=46.0),
    )
}
XM430_W210 = XM430_MODELS[1030]
XM430_W350 = XM430_MODELS[1020]


def xm430_model(model: int | str) -> Xm430Model:
    """The supported XM430 for a model number or name ('XM430-W350', 'W350', 1020); ValueError otherwise."""
    for m in XM430_MODELS.values():
        if model == m.model_number or str(model).upper() in (m.name, m.name.split("-", 1)[1], str(m.model_number)):
            return m
    raise ValueError(f"servo model {model!r} is not supported; supported: {supported_models()}")


def supported_models() -> str:
    """The supported models as text, e.g. 'XM430-W210 (1030), XM430-W350 (1020)'."""
    return ", ".join(f"{m.name} ({m.model_number})" for m in XM430_MODELS.values())


@dataclass(frozen=True)
class Field:
    """One control-table entry: address, byte size, EEPROM (locked while torque is on), writable, signed,
    factory value and the published Range (None: no range given, or it depends on other items)."""

    name: str
    address: int
    size: int
    eeprom: bool
    writable: bool
    signed: bool = False
    default: int = 0
    range: tuple[int, int] | None = None


def _f(name: str, address: int, size: int, access: str, default: int = 0, signed: bool = False,
       lo: int | None = None, hi: int | None = None) -> Field:
    return Field(name, address, size, eeprom=address < 64, writable="W" in access, signed=signed, default=default,
                 range=None if lo is None or hi is None else (lo, hi))


# The whole published XM430 control table, EEPROM 0-63 and RAM 64-147 (firmware 45+: Startup
# Configuration 60, Backup Ready 147), with factory values and Ranges; Model Number and Velocity Limit
# differ per model (`control_table(model)`). Indirect Address / Data (168-661) are not modelled.
XM430_CONTROL_TABLE: tuple[Field, ...] = (
    _f("model_number", 0, 2, "R", XM430_W210.model_number),
    _f("model_information", 2, 4, "R"),
    _f("firmware_version", 6, 1, "R", 48),
    _f("id", 7, 1, "RW", 1, lo=0, hi=252),
    _f("baud_rate", 8, 1, "RW", 1, lo=0, hi=7),
    _f("return_delay_time", 9, 1, "RW", 250, lo=0, hi=254),
    _f("drive_mode", 10, 1, "RW", 0, lo=0, hi=5),
    _f("operating_mode", 11, 1, "RW", 3, lo=0, hi=16),
    _f("secondary_id", 12, 1, "RW", 255),
    _f("protocol_type", 13, 1, "RW", 2, lo=1, hi=2),
    _f("homing_offset", 20, 4, "RW", 0, signed=True, lo=-1_044_479, hi=1_044_479),
    _f("moving_threshold", 24, 4, "RW", 10, lo=0, hi=1023),
    _f("temperature_limit", 31, 1, "RW", 80, lo=0, hi=100),
    _f("max_voltage_limit", 32, 2, "RW", 160, lo=95, hi=160),
    _f("min_voltage_limit", 34, 2, "RW", 95, lo=95, hi=160),
    _f("pwm_limit", 36, 2, "RW", 885, lo=0, hi=885),
    _f("current_limit", 38, 2, "RW", 1193, lo=0, hi=1193),
    _f("velocity_limit", 44, 4, "RW", XM430_W210.velocity_limit, lo=0, hi=1023),
    _f("max_position_limit", 48, 4, "RW", 4095, lo=0, hi=4095),
    _f("min_position_limit", 52, 4, "RW", 0, lo=0, hi=4095),
    _f("startup_configuration", 60, 1, "RW", 0, lo=0, hi=3),
    _f("shutdown", 63, 1, "RW", 0b110100),  # overheating, electrical shock, overload turn torque off
    _f("torque_enable", 64, 1, "RW", lo=0, hi=1),
    _f("led", 65, 1, "RW", lo=0, hi=1),
    _f("status_return_level", 68, 1, "RW", 2, lo=0, hi=2),
    _f("registered_instruction", 69, 1, "R"),
    _f("hardware_error_status", 70, 1, "R"),
    _f("velocity_i_gain", 76, 2, "RW", 1920, lo=0, hi=16383),
    _f("velocity_p_gain", 78, 2, "RW", 100, lo=0, hi=16383),
    _f("position_d_gain", 80, 2, "RW", 0, lo=0, hi=16383),
    _f("position_i_gain", 82, 2, "RW", 0, lo=0, hi=16383),
    _f("position_p_gain", 84, 2, "RW", 800, lo=0, hi=16383),
    _f("feedforward_2nd_gain", 88, 2, "RW", 0, lo=0, hi=16383),
    _f("feedforward_1st_gain", 90, 2, "RW", 0, lo=0, hi=16383),
    _f("bus_watchdog", 98, 1, "RW", lo=0, hi=127),
    _f("goal_pwm", 100, 2, "RW", 885),
    _f("goal_current", 102, 2, "RW", 1193),
    _f("goal_velocity", 104, 4, "RW", 0, signed=True),
    _f("profile_acceleration", 108, 4, "RW", lo=0, hi=32767),
    _f("profile_velocity", 112, 4, "RW", lo=0, hi=32767),
    _f("goal_position", 116, 4, "RW", 0, signed=True),
    _f("realtime_tick", 120, 2, "R"),
    _f("moving", 122, 1, "R"),
    _f("moving_status", 123, 1, "R"),
    _f("present_pwm", 124, 2, "R", 0, signed=True),
    _f("present_current", 126, 2, "R", 0, signed=True),
    _f("present_velocity", 128, 4, "R", 0, signed=True),
    _f("present_position", 132, 4, "R", 0, signed=True),
    _f("velocity_trajectory", 136, 4, "R", 0, signed=True),
    _f("position_trajectory", 140, 4, "R", 0, signed=True),
    _f("present_input_voltage", 144, 2, "R", 120),
    _f("present_temperature", 146, 1, "R", 30),
    _f("backup_ready", 147, 1, "R", 0),
)
FIELDS: dict[str, Field] = {f.name: f for f in XM430_CONTROL_TABLE}


def control_table(model: Xm430Model) -> tuple[Field, ...]:
    """The control table of one model: its Model Number and factory Velocity Limit."""
    own = {"model_number": model.model_number, "velocity_limit": model.velocity_limit}
    return tuple(replace(f, default=own[f.name]) if f.name in own else f for f in XM430_CONTROL_TABLE)
CONTROL_TABLE_SIZE = 148  # addresses 0..147


def field_at(address: int) -> Field | None:
    """The control-table field that starts at `address`, if any."""
    for f in XM430_CONTROL_TABLE:
        if f.address == address:
            return f
    return None


def register_name(address: int, size: int) -> str:
    """A readable name for a register access, e.g. 'Present Position (132)'."""
    def title(f: Field) -> str:
        return f"{f.name.replace('_', ' ').title()} ({f.address})"

    f = field_at(address)
    if f is not None and f.size == size:
        return title(f)
    inside = [g for g in XM430_CONTROL_TABLE if address <= g.address and g.address + g.size <= address + size]
    if f is not None and inside and inside[-1].address + inside[-1].size == address + size:
        return f"{title(inside[0])} .. {title(inside[-1])}"
    return f"address {address} ({size} bytes)"


def decode_hardware_error(bits: int) -> list[str]:
    """Names of the Hardware Error Status bits that are set."""
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if bits & (1 << bit)]
    unknown = bits & ~sum(1 << b for b in HARDWARE_ERROR_BITS) & 0xFF
    if unknown:
        names.append(f"unknown bits 0x{unknown:02x}")
    return names


def describe_hardware_error(bits: int) -> str:
    """Hardware Error Status as text, e.g. 'overload error (0x20)'."""
    if not bits:
        return "no hardware error"
    return ", ".join(decode_hardware_error(bits)) + f" (0x{bits:02x})"


def to_signed(value: int, size: int) -> int:
    """Two's-complement interpretation of an unsigned `size`-byte value."""
    bits = 8 * size
    return value - (1 << bits) if value & (1 << (bits - 1)) else value


def rad_s_to_velocity_units(v: float) -> int:
    """rad/s -> Profile Velocity units (0.229 rev/min)."""
    return int(round(v * 60.0 / (2.0 * 3.141592653589793) / VELOCITY_UNIT_RPM))


def velocity_units_to_rad_s(units: int) -> float:
    """Present/Profile Velocity units (0.229 rev/min) -> rad/s."""
    return units * VELOCITY_UNIT_RPM * 2.0 * 3.141592653589793 / 60.0


def rad_s2_to_acceleration_units(a: float) -> int:
    """rad/s^2 -> Profile Acceleration units (214.577 rev/min^2)."""
    return int(round(a * 3600.0 / (2.0 * 3.141592653589793) / ACCELERATION_UNIT_RPM2))


def acceleration_units_to_rad_s2(units: int) -> float:
    """Profile Acceleration units (214.577 rev/min^2) -> rad/s^2."""
    return units * ACCELERATION_UNIT_RPM2 * 2.0 * 3.141592653589793 / 3600.0


# -- errors and the bus interface ----------------------------------------------------------------------

# What a vanishing USB adapter raises under the SDK: EIO from tcflush/tcgetattr is termios.error (not an
# OSError); pyserial's SerialException ("device reports readiness to read but returned no data") is one.
try:
    from serial import SerialException
except ImportError:  # pragma: no cover - pyserial comes with dynamixel-sdk
    SerialException = OSError
PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, termios.error, SerialException)


_Value = TypeVar("_Value")


class SerialLine(Protocol):
    """What _drain uses of the pyserial Serial the SDK's PortHandler opens."""

    @property
    def in_waiting(self) -> int: ...
    def read(self, size: int = 1) -> bytes: ...


class SdkPort(Protocol):
    """What the driver uses of a dynamixel_sdk PortHandler (the SDK ships no type information)."""

    is_open: bool
    is_using: bool
    ser: SerialLine

    def closePort(self) -> None: ...  # noqa: N802 - the SDK's names


class SdkPacketHandler(Protocol):
    """What the driver uses of a dynamixel_sdk Protocol 2.0 packet handler: each call -> (..., result, error)."""

    def ping(self, port: SdkPort, dxl_id: int) -> tuple[int, int, int]: ...
    def readTxRx(self, port: SdkPort, dxl_id: int, address: int,  # noqa: N802
                 length: int) -> tuple[list[int], int, int]: ...
    def writeTxRx(self, port: SdkPort, dxl_id: int, address: int,  # noqa: N802
                  length: int, data: list[int]) -> tuple[int, int]: ...
    def reboot(self, port: SdkPort, dxl_id: int) -> tuple[int, int]: ...
    def getRxPacketError(self, error: int) -> str: ...  # noqa: N802
    def getTxRxResult(self, result: int) -> str: ...  # noqa: N802


class DynamixelError(RuntimeError):
    """A Dynamixel transaction failed: names the port, servo id, register and the SDK's error text."""

    def __init__(self, message: str, port: str = "", servo_id: int | None = None, register: str = "",
                 detail: str = "", communication: bool = True) -> None:
        super().__init__(message)
        self.port = port
        self.servo_id = servo_id
        self.register = register
        self.detail = detail
        # True: nothing (or garbage) came back; False: the servo answered and refused (error byte).
        self.communication = communication


class ServoBus(Protocol):
    """A Dynamixel Protocol 2.0 bus: what the turntable needs from a transport."""

    port: str

    def open(self) -> None:
        """Open the port (idempotent)."""

    def close(self) -> None:
        """Close the port (idempotent)."""

    def ping(self, servo_id: int) -> int:
        """Ping a servo; returns its model number."""

    def read(self, servo_id: int, address: int, size: int) -> bytes:
        """Read `size` bytes of the control table from `address`."""

    def write(self, servo_id: int, address: int, data: bytes) -> None:
        """Write bytes into the control table at `address` and wait for the status packet."""

    def reboot(self, servo_id: int) -> None:
        """Reboot the servo (clears Hardware Error Status; RAM back to defaults)."""

    @property
    def alert(self) -> bool:
        """The alert bit (hardware error present) of the last status packet."""


class DynamixelBus:
    """`ServoBus` over dynamixel-sdk 4.1 (PortHandler + Protocol 2.0 PacketHandler), thread-safe.

    Communication failures (no or corrupt status packet) are retried `retries` times, `retry_delay`
    seconds apart (a late answer then lands before the SDK flushes the input at the next send), then
    raise `DynamixelError`. A servo that answers with an error byte (range, access, ...) is not retried.
    `packet_timeout` (seconds) is the least time to wait for a status packet: the SDK's own ~34 ms
    (2 x the FTDI latency timer + 2 ms) is tight on a loaded host.
    """

    def __init__(self, port: str, baud_rate: int = 57600, retries: int = 3, retry_delay: float = 0.02,
                 packet_timeout: float = 0.05) -> None:
        if baud_rate not in BAUD_RATES:
            raise ValueError(f"baud_rate {baud_rate} is not one the XM430 supports: {sorted(BAUD_RATES)}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.port = port
        self.baud_rate = baud_rate
        self.retries = retries
        self.retry_delay = retry_delay
        self.packet_timeout = packet_timeout
        self._lock = threading.Lock()
        self._port_handler: SdkPort | None = None
        self._packet_handler: SdkPacketHandler | None = None
        self._alert = False
        self._stale = False  # a status packet may still be on its way (the last attempt got none)

    @property
    def alert(self) -> bool:
        """The alert bit (hardware error present) of the last status packet."""
        return self._alert

    def open(self) -> None:
        """Open the serial port at the baud rate; DynamixelError naming the port if that fails."""
        from dynamixel_sdk import PortHandler

        with self._lock:
            if self._port_handler is not None and self._port_handler.is_open:
                return
            handler = _port_handler_class(PortHandler)(self.port)
            handler.min_packet_timeout_ms = self.packet_timeout * 1000.0
            try:
                ok = handler.openPort() and handler.setBaudRate(self.baud_rate)
            except Exception as exc:  # noqa: BLE001 - pyserial raises SerialException / OSError / termios.error
                raise DynamixelError(f"cannot open Dynamixel port {self.port!r} at {self.baud_rate} baud: {exc}",
                                     port=self.port, detail=str(exc)) from exc
            if not ok:
                raise DynamixelError(f"cannot open Dynamixel port {self.port!r} at {self.baud_rate} baud",
                                     port=self.port)
            self._port_handler = handler
            self._packet_handler = packet_handler()
            self._stale = False

    def close(self) -> None:
        """Close the serial port (idempotent)."""
        with self._lock:
            if self._port_handler is not None and self._port_handler.is_open:
                try:
                    self._port_handler.closePort()
                except PORT_ERRORS:
                    pass  # the adapter is already gone
            self._port_handler = None

    def ping(self, servo_id: int) -> int:
        """Ping a servo; returns its model number."""
        return self._transact("ping", servo_id, "Model Number (ping)",
                              lambda ph, port: ph.ping(port, servo_id))

    def read(self, servo_id: int, address: int, size: int) -> bytes:
        """Read `size` bytes of the control table from `address`."""
        data = self._transact("read", servo_id, register_name(address, size),
                              lambda ph, port: ph.readTxRx(port, servo_id, address, size))
        if len(data) != size:
            raise DynamixelError(
                f"Dynamixel read of {register_name(address, size)} on {self.port}, id {servo_id}: "
                f"got {len(data)} bytes instead of {size}", port=self.port, servo_id=servo_id,
                register=register_name(address, size))
        return bytes(data)

    def write(self, servo_id: int, address: int, data: bytes) -> None:
        """Write bytes into the control table at `address` and wait for the status packet."""
        self._transact("write", servo_id, register_name(address, len(data)),
                       lambda ph, port: (None, *ph.writeTxRx(port, servo_id, address, len(data), list(data))))

    def reboot(self, servo_id: int) -> None:
        """Reboot the servo (clears Hardware Error Status; RAM back to defaults)."""
        self._transact("reboot", servo_id, "(reboot)",
                       lambda ph, port: (None, *ph.reboot(port, servo_id)))

    def _transact(self, op: str, servo_id: int, register: str,
                  call: Callable[[SdkPacketHandler, SdkPort], tuple[_Value, int, int]]) -> _Value:
        """Run one SDK call with bounded retries on communication errors."""
        from dynamixel_sdk import COMM_SUCCESS

        last = ""
        attempts = self.retries + 1
        for attempt in range(attempts):
            with self._lock:
                if self._port_handler is None or self._packet_handler is None:  # open() sets both
                    raise DynamixelError(f"Dynamixel port {self.port!r} is not open ({op} of {register}, "
                                         f"id {servo_id})", port=self.port, servo_id=servo_id, register=register)
                ph, port = self._packet_handler, self._port_handler
                try:
                    if self._stale:
                        _drain(port, self.packet_timeout)
                        self._stale = False
                    value, result, error = call(ph, port)
                except PORT_ERRORS as exc:  # the adapter went away under us (USB unplugged)
                    port.is_using = False  # the SDK leaves its busy flag set when a read/write raises
                    last = f"port error: {_error_text(exc)}"
                else:
                    if result == COMM_SUCCESS:
                        self._alert = bool(error & ALERT_BIT)
                        refusal = error & ~ALERT_BIT
                        if refusal:
                            text = ph.getRxPacketError(refusal)
                            raise DynamixelError(
                                f"Dynamixel {op} of {register} on {self.port}, id {servo_id} was refused by the "
                                f"servo: {text} (error 0x{error:02x})", port=self.port, servo_id=servo_id,
                                register=register, detail=text, communication=False)
                        return value
                    last = ph.getTxRxResult(result)
                    self._stale = True
            if attempt + 1 < attempts:
                time.sleep(self.retry_delay)
        raise DynamixelError(
            f"Dynamixel {op} of {register} on {self.port}, id {servo_id} failed after {attempts} attempts: {last} "
            f"(check power, cable, baud rate {self.baud_rate} and servo id)",
            port=self.port, servo_id=servo_id, register=register, detail=last)


def _port_handler_class(base: Any) -> type:
    """The SDK's PortHandler with a lower bound on the status-packet timeout (`base`: the untyped SDK class)."""

    class _PortHandler(base):
        min_packet_timeout_ms = 0.0
        packet_timeout: float  # ms, set by the SDK's setPacketTimeout

        def setPacketTimeout(self, packet_length):  # noqa: N802 - the SDK's name
            super().setPacketTimeout(packet_length)
            self.packet_timeout = max(self.packet_timeout, self.min_packet_timeout_ms)

    return _PortHandler


def _error_text(exc: BaseException) -> str:
    """termios.error carries (errno, text) in args; show it like an OSError."""
    if isinstance(exc, termios.error) and len(exc.args) == 2:
        return f"[Errno {exc.args[0]}] {exc.args[1]}"
    return str(exc)


def _drain(port: SdkPort, quiet: float) -> None:
    """Read and drop input until the line has been quiet for `quiet` seconds (at most 4 x `quiet`).

    After an attempt that got no status packet, its answer may still arrive: the SDK flushes the input
    only just before it sends, so an answer landing after that flush would be taken for the next one.
    """
    ser = port.ser
    deadline = time.monotonic() + 4 * quiet
    last = time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - last < quiet:
        if ser.in_waiting:
            ser.read(ser.in_waiting)
            last = time.monotonic()
        else:
            time.sleep(0.002)


def _status_params(txpacket: list[int]) -> int | None:
    """How many parameters the status packet to this instruction carries (None: any)."""
    from dynamixel_sdk import INST_PING, INST_READ

    instruction = txpacket[7]
    if instruction == INST_PING:
        return 3  # model number (2) + firmware version
    if instruction == INST_READ:
        return txpacket[10] | (txpacket[11] << 8)
    if instruction in (0x03, 0x04, 0x05, 0x06, 0x08, 0x10):  # write, reg write, action, reset, reboot, clear
        return 0
    return None


def _sdk_sends_stuffed(handler_class: type) -> bool:
    """Whether the SDK's own txPacket byte-stuffs (4.1.0 computes the stuffed packet and drops it)."""
    class _Capture:
        is_using = False
        written: list[int] = []

        def clearPort(self) -> None:  # noqa: N802 - the SDK's name
            pass

        def writePort(self, packet: list[int]) -> int:  # noqa: N802
            self.written = list(packet)
            return len(packet)

    capture = _Capture()
    packet = [0] * 20
    packet[4], packet[5], packet[6], packet[7] = 1, 9, 0, 0x03  # write to id 1: address 2 bytes + 4 data
    packet[8:14] = [0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00]
    handler_class().txPacket(capture, packet)
    return capture.written[10:15] == [0xFF, 0xFF, 0xFD, 0xFD, 0x00]


_PACKET_HANDLER_CLASS: type | None = None


def packet_handler():
    """A Protocol 2.0 packet handler that byte-stuffs what it sends and skips stale status packets."""
    global _PACKET_HANDLER_CLASS
    if _PACKET_HANDLER_CLASS is None:
        _PACKET_HANDLER_CLASS = _packet_handler_class()
    return _PACKET_HANDLER_CLASS()


def _packet_handler_class(base: Any = None) -> type:
    """The SDK's Protocol 2.0 handler (or `base`) with the stuffing fix where it needs one."""
    from dynamixel_sdk import COMM_PORT_BUSY, COMM_SUCCESS, COMM_TX_ERROR, COMM_TX_FAIL, TXPACKET_MAX_LEN
    from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler

    base = Protocol2PacketHandler if base is None else base
    sdk_stuffs = _sdk_sends_stuffed(base)

    class _PacketHandler(base):
        stuffing_workaround = not sdk_stuffs

        def txPacket(self, port, txpacket):  # noqa: N802 - the SDK's name
            if sdk_stuffs:
                return super().txPacket(port, txpacket)
            # The SDK 4.1.0 body with the one fix: send what addStuffing returns.
            if port.is_using:
                return COMM_PORT_BUSY
            port.is_using = True
            stuffed = self.addStuffing(txpacket)
            total = (stuffed[5] | (stuffed[6] << 8)) + 7
            if total > TXPACKET_MAX_LEN:
                port.is_using = False
                return COMM_TX_ERROR
            stuffed[0:4] = [0xFF, 0xFF, 0xFD, 0x00]
            crc = self.updateCRC(0, stuffed, total - 2)
            stuffed[total - 2], stuffed[total - 1] = crc & 0xFF, crc >> 8
            # the caller's list too: txRxPacket reads id, instruction and read length from it
            txpacket[:total] = stuffed[:total]
            port.clearPort()
            if port.writePort(stuffed[:total]) != total:
                port.is_using = False
                return COMM_TX_FAIL
            return COMM_SUCCESS

        def txRxPacket(self, port, txpacket):  # noqa: N802
            # The SDK takes any status packet of the right id; also require the parameter count of this
            # instruction, so a late answer to an earlier one is skipped, not taken for this one.
            expected = _status_params(txpacket)
            instruction, servo_id = txpacket[7], txpacket[4]
            if expected is None or servo_id == 0xFE or instruction == 0x05:
                return super().txRxPacket(port, txpacket)
            result = self.txPacket(port, txpacket)
            if result != COMM_SUCCESS:
                return None, result, 0
            port.setPacketTimeout(expected + 11)  # the status packet's length (11 with no parameters)
            while True:
                rxpacket, result = self.rxPacket(port, False)
                if result != COMM_SUCCESS:
                    return rxpacket, result, 0
                params = (rxpacket[5] | (rxpacket[6] << 8)) - 4
                refused = params == 0 and rxpacket[8] & 0x7F  # an error status carries no data
                if rxpacket[4] == servo_id and (params == expected or refused):
                    return rxpacket, result, rxpacket[8]

    return _PacketHandler


# -- one XM430 on a bus --------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotionState:
    """Moving flag, Present Velocity (raw units) and Present Position (ticks) read in one packet."""

    moving: bool
    velocity: int
    position: int
    alert: bool


class Xm430:
    """One XM430 servo on a `ServoBus`, with named registers in control-table units."""

    def __init__(self, bus: ServoBus, servo_id: int) -> None:
        if not 0 <= servo_id <= 252:
            raise ValueError(f"servo_id must be 0..252, got {servo_id}")
        self.bus = bus
        self.servo_id = servo_id

    def ping(self) -> int:
        """Model number reported by ping."""
        return self.bus.ping(self.servo_id)

    def read_field(self, name: str) -> int:
        """Read a named control-table field as an int (signed where the field is)."""
        f = FIELDS[name]
        value = int.from_bytes(self.bus.read(self.servo_id, f.address, f.size), "little")
        return to_signed(value, f.size) if f.signed else value

    def write_field(self, name: str, value: int) -> None:
        """Write a named control-table field."""
        f = FIELDS[name]
        lo, hi = (-(1 << (8 * f.size - 1)), (1 << (8 * f.size - 1)) - 1) if f.signed else (0, (1 << (8 * f.size)) - 1)
        if not lo <= value <= hi:
            raise ValueError(f"{name} value {value} does not fit {f.size} bytes ({lo}..{hi})")
        self.bus.write(self.servo_id, f.address, int(value).to_bytes(f.size, "little", signed=f.signed))

    def set_torque(self, on: bool) -> None:
        """Torque Enable on/off."""
        self.write_field("torque_enable", 1 if on else 0)

    def torque_enabled(self) -> bool:
        """Torque Enable."""
        return bool(self.read_field("torque_enable"))

    def set_operating_mode(self, mode: int) -> None:
        """Operating Mode (EEPROM: torque must be off)."""
        self.write_field("operating_mode", mode)

    def set_profile(self, velocity_units: int, acceleration_units: int) -> None:
        """Profile Acceleration then Profile Velocity, in control-table units."""
        self.write_field("profile_acceleration", acceleration_units)
        self.write_field("profile_velocity", velocity_units)

    def set_goal_position(self, ticks: int) -> None:
        """Goal Position, ticks."""
        self.write_field("goal_position", ticks)

    def present_position(self) -> int:
        """Present Position, ticks."""
        return self.read_field("present_position")

    def present_velocity(self) -> int:
        """Present Velocity, 0.229 rev/min units."""
        return self.read_field("present_velocity")

    def moving(self) -> bool:
        """Moving flag."""
        return bool(self.read_field("moving"))

    def hardware_error_status(self) -> int:
        """Hardware Error Status bits."""
        return self.read_field("hardware_error_status")

    def motion_state(self) -> MotionState:
        """Moving, Present Velocity and Present Position in one read (addresses 122..135)."""
        start = FIELDS["moving"].address
        end = FIELDS["present_position"].address + 4
        raw = self.bus.read(self.servo_id, start, end - start)
        vel = FIELDS["present_velocity"].address - start
        pos = FIELDS["present_position"].address - start
        return MotionState(
            moving=bool(raw[0]),
            velocity=int.from_bytes(raw[vel:vel + 4], "little", signed=True),
            position=int.from_bytes(raw[pos:pos + 4], "little", signed=True),
            alert=self.bus.alert,
        )

    def reboot(self) -> None:
        """Reboot the servo (clears a hardware error)."""
        self.bus.reboot(self.servo_id)
