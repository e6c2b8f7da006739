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


# Cross-process timing (emulator replies, camera frames, discovery) on a shared 2-core machine: a failure
# is retried twice and reported as a rerun in the summary, so a real regression still fails.
pytestmark = pytest.mark.flaky(reruns=2)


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


def test_registers_round_trip(servo, emulator):
    assert servo.ping() == 1020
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


def test_refusal_names_port_id_register_and_sdk_text(servo, emulator):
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
    assert servo.ping() == 1020  # the same bus works again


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
