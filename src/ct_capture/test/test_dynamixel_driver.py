"""DynamixelBus (dynamixel-sdk) and Xm430 against the emulator on a pty: the code path of the hardware."""
from __future__ import annotations

import time

import pytest

from ct_capture.dynamixel import (
    DynamixelBus,
    DynamixelError,
    Xm430,
    acceleration_units_to_rad_s2,
    decode_hardware_error,
    describe_hardware_error,
    rad_s2_to_acceleration_units,
    rad_s_to_velocity_units,
    velocity_units_to_rad_s,
)
from ct_capture.xm430_emulator import Xm430Emulator


@pytest.fixture
def emulator():
    emu = Xm430Emulator(initial_position=2048)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def servo(emulator):
    bus = DynamixelBus(emulator.port, baud_rate=57600, retries=2)
    bus.open()
    yield Xm430(bus, 1)
    bus.close()


@pytest.fixture
def patient_servo(emulator):
    """For tests that count packets: a timeout the emulator thread meets even on a loaded machine.

    With the driver's 50 ms default, a late answer is (rightly) a timeout and a retry, one packet more.
    """
    bus = DynamixelBus(emulator.port, baud_rate=57600, retries=2, packet_timeout=1.0)
    bus.open()
    yield Xm430(bus, 1)
    bus.close()


def test_registers_round_trip(servo, emulator):
    assert servo.ping() == 1030  # XM430-W210 (ROBOTIS e-Manual)
    assert servo.present_position() == 2048
    servo.set_operating_mode(4)
    servo.set_profile(100, 30)
    assert servo.read_field("profile_velocity") == 100 and servo.read_field("profile_acceleration") == 30
    servo.set_torque(True)
    assert servo.torque_enabled() and emulator.state.torque_enabled
    servo.set_goal_position(-100)  # extended position mode: negative goals are fine
    assert servo.moving()
    deadline = time.monotonic() + 5
    while servo.moving() and time.monotonic() < deadline:
        time.sleep(0.01)
    m = servo.motion_state()
    assert (m.moving, m.velocity, m.position, m.alert) == (False, 0, -100, False)
    assert servo.hardware_error_status() == 0


def test_refusal_names_port_id_register_and_sdk_text(patient_servo, emulator):
    servo = patient_servo
    servo.set_torque(True)
    with pytest.raises(DynamixelError) as err:
        servo.set_operating_mode(4)  # EEPROM while torque is on
    e = err.value
    assert not e.communication and e.port == emulator.port and e.servo_id == 1
    assert "Operating Mode (11)" in str(e) and emulator.port in str(e) and "id 1" in str(e)
    assert "Writing or Reading is not available" in str(e)  # the SDK's text for the access error
    received = emulator.state.packets_received
    with pytest.raises(DynamixelError, match="Goal Position.*out of range|Goal Position.*exceeds the limit"):
        servo.set_goal_position(9999)  # position mode: 0..4095
    assert emulator.state.packets_received == received + 1  # a refusal is not retried


def test_unplug_retries_then_clear_error(servo, emulator):
    emulator.unplug()
    before = emulator.state.packets_received
    start = time.monotonic()
    with pytest.raises(DynamixelError) as err:
        servo.present_position()
    elapsed = time.monotonic() - start
    e = err.value
    assert e.communication and e.register == "Present Position (132)"
    assert "failed after 3 attempts" in str(e) and "There is no status packet" in str(e)
    assert emulator.port in str(e) and "id 1" in str(e) and "baud rate 57600" in str(e)
    assert elapsed < 1.0  # bounded: 3 x (50 ms packet timeout + 20 ms retry delay)
    assert emulator.state.packets_received == before  # unplugged: nothing arrived
    emulator.replug()
    assert servo.ping() == 1030  # the same bus works again


def test_latency_longer_than_timeout_is_retried(servo, emulator):
    emulator.latency = 1.0  # far beyond the 50 ms packet timeout, and the whole retry window on a slow machine
    before = emulator.state
    with pytest.raises(DynamixelError, match="failed after 3 attempts"):
        servo.present_position()
    deadline = time.monotonic() + 6
    while emulator.state.packets_answered - before.packets_answered < 3 and time.monotonic() < deadline:
        time.sleep(0.02)  # the late answers trickle in; the next transaction flushes them
    assert emulator.state.packets_received - before.packets_received == 3
    emulator.latency = 0.005  # slow but in time
    assert servo.present_position() == 2048


def test_wrong_baud_rate_is_no_answer(emulator):
    bus = DynamixelBus(emulator.port, baud_rate=1_000_000, retries=0)
    bus.open()
    with pytest.raises(DynamixelError, match="baud rate 1000000"):
        Xm430(bus, 1).ping()
    bus.close()


def test_wrong_id_and_missing_port(emulator, tmp_path):
    bus = DynamixelBus(emulator.port, retries=0)
    bus.open()
    with pytest.raises(DynamixelError, match="id 2"):
        Xm430(bus, 2).ping()
    bus.close()
    missing = str(tmp_path / "ttyUSB9")
    with pytest.raises(DynamixelError, match="cannot open Dynamixel port .*ttyUSB9"):
        DynamixelBus(missing).open()
    with pytest.raises(ValueError, match="baud_rate 12345"):
        DynamixelBus(missing, baud_rate=12345)


def test_alert_bit_reported_after_hardware_error(servo, emulator):
    servo.set_torque(True)
    emulator.inject_hardware_error(0x20 | 0x04)
    m = servo.motion_state()
    assert m.alert and servo.hardware_error_status() == 0x24 and not servo.torque_enabled()
    assert decode_hardware_error(0x24) == ["overheating error", "overload error"]
    assert describe_hardware_error(0x39) == ("input voltage error, motor encoder error, electrical shock error, "
                                             "overload error (0x39)")
    servo.reboot()
    assert servo.hardware_error_status() == 0 and not servo.bus.alert


def test_unit_conversions():
    assert rad_s_to_velocity_units(velocity_units_to_rad_s(330)) == 330
    assert velocity_units_to_rad_s(330) == pytest.approx(330 * 0.229 * 2 * 3.141592653589793 / 60)
    assert rad_s2_to_acceleration_units(acceleration_units_to_rad_s2(27)) == 27
    assert acceleration_units_to_rad_s2(1) == pytest.approx(214.577 / 3600 * 2 * 3.141592653589793)


def test_adapter_error_is_a_clear_error_and_reopen_recovers(emulator):
    bus = DynamixelBus(emulator.port, retries=1)
    bus.open()
    bus._port_handler.ser.close()  # the serial device vanished under the SDK (USB adapter pulled)
    with pytest.raises(DynamixelError, match=r"Present Position \(132\).*failed after 2 attempts: port error"):
        Xm430(bus, 1).present_position()
    bus.close()
    bus.open()
    assert Xm430(bus, 1).present_position() == 2048  # not stuck on the SDK's "port is in use" flag
    bus.close()


def test_packet_timeout_waits_longer_than_the_sdk_default(emulator):
    emulator.latency = 0.04  # later than the SDK's own ~37 ms, within the bus's 50 ms
    bus = DynamixelBus(emulator.port, retries=0, packet_timeout=0.08)
    bus.open()
    assert Xm430(bus, 1).present_position() == 2048
    bus.close()


def test_vanishing_adapter_master_closed_is_a_port_error_then_the_new_adapter_works(tmp_path):
    """What the kernel does when the USB adapter goes: the tty hangs up (here: the pty's master closes).

    The SDK's tcflush then raises termios.error (EIO), which is not an OSError: it must still come out
    as a DynamixelError, and the bus must open the adapter's new device behind the same link.
    """
    emu = Xm430Emulator(initial_position=2048)
    emu.link = tmp_path / "ttyDXL"
    emu.start()
    try:
        bus = DynamixelBus(str(emu.link), retries=1)
        bus.open()
        servo = Xm430(bus, 1)
        assert servo.present_position() == 2048
        emu.vanish()
        with pytest.raises(DynamixelError, match=r"Present Position \(132\).*failed after 2 attempts: port error: "
                                                 r"\[Errno 5\] Input/output error") as err:
            servo.present_position()
        assert err.value.communication
        bus.close()  # closing a vanished port is fine too
        emu.reappear()
        bus.open()
        assert servo.ping() == 1030 and servo.present_position() == 2048
        bus.close()
    finally:
        emu.stop()


def test_parameters_are_byte_stuffed_on_the_wire():
    """A parameter run FF FF FD must go out as FF FF FD FD (dynamixel-sdk 4.1.0 sends it raw)."""
    import os
    import select
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        bus = DynamixelBus(os.ttyname(slave), retries=0, packet_timeout=0.02)
        bus.open()
        goal = -131073  # Goal Position in extended position mode: little-endian FF FF FD FF
        assert goal.to_bytes(4, "little", signed=True) == b"\xff\xff\xfd\xff"
        with pytest.raises(DynamixelError, match="no status packet"):
            Xm430(bus, 1).set_goal_position(goal)  # nobody answers on this pty
        wire = b""
        while select.select([master], [], [], 0.1)[0]:
            wire += os.read(master, 4096)
        bus.close()
    finally:
        os.close(master)
        os.close(slave)
    # header, id 1, length 10 (9 + the stuffed byte), write, address 116, FF FF FD FD FF, CRC over it all
    assert wire[:8] == bytes([0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x0A, 0x00, 0x03])
    assert wire[8:15] == bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0xFF])
    from ct_capture.xm430_emulator import crc16

    assert len(wire) == 17 and crc16(wire[:-2]) == int.from_bytes(wire[-2:], "little")


def test_goal_that_needs_stuffing_reaches_the_servo(servo, emulator):
    """The emulator re-synchronises on an unstuffed FF FF FD like firmware: only a stuffed packet lands."""
    servo.set_operating_mode(4)
    servo.set_profile(0, 0)
    servo.set_torque(True)
    servo.set_goal_position(-131073)
    assert emulator.state.goal_position == -131073


def test_stuffing_workaround_is_off_when_the_sdk_is_fixed():
    """With an SDK whose txPacket already stuffs, the driver must not stuff twice."""
    from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler

    from ct_capture.dynamixel import _packet_handler_class, _sdk_sends_stuffed

    class FixedSdk(Protocol2PacketHandler):
        def addStuffing(self, packet):  # noqa: N802 - a fix of the SDK: stuff the caller's packet in place
            stuffed = super().addStuffing(list(packet))
            packet[:len(stuffed)] = stuffed
            return packet

    assert not _sdk_sends_stuffed(Protocol2PacketHandler)  # 4.1.0: the defect is there
    assert _sdk_sends_stuffed(FixedSdk)

    class Capture:
        is_using = False
        written: list[int] = []

        def clearPort(self):  # noqa: N802
            pass

        def writePort(self, packet):  # noqa: N802
            self.written = list(packet)
            return len(packet)

    for base, workaround in ((Protocol2PacketHandler, True), (FixedSdk, False)):
        handler = _packet_handler_class(base)()
        assert handler.stuffing_workaround is workaround
        port = Capture()
        packet = [0] * 16  # as the SDK makes it: 7 header bytes + length 9
        packet[4:14] = [1, 9, 0, 0x03, 0x74, 0x00, 0xFF, 0xFF, 0xFD, 0xFF]
        handler.txPacket(port, packet)
        assert port.written[10:15] == [0xFF, 0xFF, 0xFD, 0xFD, 0xFF] and len(port.written) == 17, base


def test_late_status_packet_is_not_taken_for_the_next_instruction():
    """An answer that arrives after its instruction timed out must not become the next one's answer."""
    emu = Xm430Emulator(initial_position=2053)  # Present Position 0x0805: its first byte is 5
    emu.start()
    try:
        # Seconds, not the driver's 50 ms: the in-process emulator must answer the next read within its
        # timeout even on a loaded machine, and the late answer must land inside that read's wait.
        bus = DynamixelBus(emu.port, retries=0, packet_timeout=1.0)
        bus.open()
        servo = Xm430(bus, 1)
        servo.write_field("profile_velocity", 77)
        for name, expected in (("hardware_error_status", 0), ("profile_velocity", 77)):
            emu.latency = 1.3  # later than the packet timeout: the read fails, its answer comes anyway
            with pytest.raises(DynamixelError, match="no status packet"):
                servo.present_position()
            emu.latency = 0.0
            # a 1-byte read would get the first byte of the late 4-byte answer (5); a 4-byte read all of it
            assert servo.read_field(name) == expected, name
        bus.close()
    finally:
        emu.stop()


def test_a_refused_read_is_still_a_refusal(patient_servo, emulator):
    """An error status carries no data: the parameter-count check must not mistake it for a stale packet."""
    received = emulator.state.packets_received
    with pytest.raises(DynamixelError, match=r"refused by the servo: .*not available.*\(error 0x07\)") as err:
        patient_servo.bus.read(1, 147, 2)  # past Backup Ready (147): access error
    assert not err.value.communication and emulator.state.packets_received == received + 1
