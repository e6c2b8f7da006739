"""The ROS-free turntable core over the real driver and the emulated XM430."""
from __future__ import annotations

import math
import time

import pytest

from ct_capture.dynamixel import DynamixelBus
from ct_capture.turntable import RAD_PER_TICK, HardwareFault, RotationCanceled, Turntable, TurntableError
from ct_capture.xm430_emulator import Xm430Emulator

FAST = dict(profile_velocity=6.0, profile_acceleration=40.0, settle_time=0.02, position_tolerance=0.005)


@pytest.fixture
def emulator():
    emu = Xm430Emulator()
    emu.start()
    yield emu
    emu.stop()


def make(emulator: Xm430Emulator, **kwargs) -> Turntable:
    options = dict(FAST)
    options.update(kwargs)
    return Turntable(DynamixelBus(emulator.port, retries=1), **options)


def test_connect_configures_mode_profile_and_torque(emulator):
    tt = make(emulator, mode="extended_position")
    tt.connect()
    s = emulator.state
    assert s.torque_enabled and s.operating_mode == 4
    assert s.profile_velocity == round(6.0 * 60 / (2 * math.pi) / 0.229)
    assert s.profile_acceleration == round(40.0 * 3600 / (2 * math.pi) / 214.577)
    tt.close()
    assert not emulator.state.torque_enabled


@pytest.mark.parametrize("zero_offset", [0.0, 1.0])
def test_position_mode_rotations_land_within_tolerance(emulator, zero_offset):
    tt = make(emulator, zero_offset=zero_offset)
    tt.connect()
    for target in (0.0, math.pi / 6, 5.9, 0.3):
        final = tt.rotate_to(target)
        assert abs(final - target) <= tt.position_tolerance
        assert abs(tt.angle() - target) <= tt.position_tolerance
        servo_angle = emulator.state.position * RAD_PER_TICK
        assert servo_angle == pytest.approx((target + zero_offset) % (2 * math.pi), abs=tt.position_tolerance)
        assert not emulator.state.moving
    tt.close()


def test_position_mode_takes_the_way_inside_one_turn(emulator):
    tt = make(emulator)
    tt.connect()
    tt.rotate_to(math.radians(330))
    seen = []
    tt.rotate_to(0.0, feedback_cb=lambda angle, moving: seen.append(angle))
    # never crosses the 0/2pi seam: angles fall monotonically from 330 deg to 0
    assert all(b <= a + 1e-9 for a, b in zip(seen, seen[1:]))
    assert max(seen) <= math.radians(330) + 0.01 and len(seen) > 5


def test_extended_mode_multi_turn_and_negative(emulator):
    tt = make(emulator, mode="extended_position", profile_velocity=7.5, profile_acceleration=80.0)
    tt.connect()
    for target in (1.2 * 2 * math.pi, -0.5):  # beyond one turn, below zero
        final = tt.rotate_to(target)
        assert final == pytest.approx(target, abs=tt.position_tolerance)
    assert emulator.state.position == pytest.approx(-0.5 / RAD_PER_TICK, abs=1)


def test_angles_beyond_the_mode_range_are_refused(emulator):
    tt = make(emulator)
    tt.connect()
    before = emulator.state.packets_received
    for bad in (2 * math.pi, -0.1, 7.0, float("nan")):
        with pytest.raises(ValueError, match=r"angle .* rad is outside the position mode range \[0.0000, 6.2832\)"):
            tt.rotate_to(bad)
    assert emulator.state.packets_received == before  # refused before anything is sent
    ext = make(emulator, mode="extended_position")
    lo, hi = ext.angle_range
    assert hi == pytest.approx(1_048_575 * RAD_PER_TICK) and lo == -hi
    with pytest.raises(ValueError, match="extended_position mode range"):
        ext.check_angle(hi + 0.01)
    ext.check_angle(-100.0)


def test_settle_time_is_waited(emulator):
    tt = make(emulator, settle_time=0.3)
    tt.connect()
    start = time.monotonic()
    tt.rotate_to(0.05)
    assert time.monotonic() - start >= 0.3


def test_hardware_error_torque_off_and_decoded_message(emulator):
    tt = make(emulator)
    tt.connect()
    start = time.monotonic()

    def overload_after_a_while(angle, moving):
        if time.monotonic() - start > 0.1 and not emulator.state.hardware_error_status:
            emulator.inject_hardware_error(0x20)

    with pytest.raises(HardwareFault, match=r"overload error \(0x20\); torque off") as err:
        tt.rotate_to(6.0, feedback_cb=overload_after_a_while)
    assert err.value.bits == 0x20
    assert not emulator.state.torque_enabled and not tt.ready
    angle, velocity, moving = tt.state()  # still observable after the fault was raised once
    assert 0 < angle < 6.0 and velocity == 0.0 and not moving
    with pytest.raises(HardwareFault, match="overload"):
        tt.check_health()
    with pytest.raises(HardwareFault, match="overload"):  # still there: the next goal is refused
        tt.rotate_to(1.0)
    assert not emulator.state.torque_enabled
    tt.servo.reboot()  # what a power cycle does
    assert tt.rotate_to(1.0) == pytest.approx(1.0, abs=tt.position_tolerance)


def test_non_shutdown_error_still_stops_the_turntable(emulator):
    tt = make(emulator)
    tt.connect()
    emulator.inject_hardware_error(0x01)  # input voltage: the servo keeps torque, we do not
    with pytest.raises(HardwareFault, match="input voltage error"):
        tt.rotate_to(2.0)
    assert not emulator.state.torque_enabled


def test_unplug_mid_rotation_is_a_clear_error_and_replug_recovers(emulator):
    tt = make(emulator)
    tt.connect()
    start = time.monotonic()

    def unplug_after_a_while(angle, moving):
        if time.monotonic() - start > 0.1 and emulator.state.plugged:
            emulator.unplug()

    with pytest.raises(TurntableError, match=r"communication failed while rotating to 5.0000 rad: .*"
                                             r"failed after 2 attempts.*There is no status packet"):
        tt.rotate_to(5.0, feedback_cb=unplug_after_a_while)
    assert not tt.connected and not tt.ready
    with pytest.raises(TurntableError, match="cannot set up the turntable"):
        tt.rotate_to(1.0)
    emulator.replug()  # power came back: torque off, RAM defaults; rotate_to sets it up again
    assert tt.rotate_to(1.0) == pytest.approx(1.0, abs=tt.position_tolerance)
    assert emulator.state.torque_enabled and tt.connected


def test_timeout_stops_and_turns_torque_off(emulator):
    tt = make(emulator, profile_velocity=1.0, profile_acceleration=5.0)
    tt.connect()
    with pytest.raises(TurntableError, match=r"did not reach 3.0000 rad within 0.2 s .*torque off"):
        tt.rotate_to(3.0, timeout=0.2)
    assert not emulator.state.torque_enabled and not emulator.state.moving


def test_cancel_stops_between_start_and_goal(emulator):
    tt = make(emulator, profile_velocity=3.0, profile_acceleration=10.0)
    tt.connect()
    start = time.monotonic()
    with pytest.raises(RotationCanceled) as err:
        tt.rotate_to(4.0, should_cancel=lambda: time.monotonic() - start > 0.3)
    stopped = err.value.angle
    assert 0.1 < stopped < 4.0 - 0.1
    assert not emulator.state.moving and emulator.state.torque_enabled
    assert tt.angle() == pytest.approx(stopped, abs=0.01)
    assert tt.rotate_to(0.5) == pytest.approx(0.5, abs=tt.position_tolerance)  # serves the next goal


def test_wrong_model_and_too_fast_profile_are_refused(emulator):
    emulator.set_field("model_number", 1060)  # an XL430 answers instead
    with pytest.raises(TurntableError, match=r"model 1060, not a supported XM430; supported: "
                                             r"XM430-W210 \(1030\), XM430-W350 \(1020\)"):
        make(emulator).connect()
    emulator.set_field("model_number", 1030)
    with pytest.raises(TurntableError, match="exceeds the servo's Velocity Limit"):
        make(emulator, profile_velocity=9.0).connect()
    assert not emulator.state.torque_enabled


@pytest.mark.parametrize("model, number, limit_rad_s", [("XM430-W210", 1030, 7.914), ("XM430-W350", 1020, 4.796)])
def test_each_xm430_model_is_served_with_its_own_velocity_limit(model, number, limit_rad_s):
    with Xm430Emulator(model=model) as emu:
        tt = make(emu, profile_velocity=3.0)
        tt.connect()  # a real W210 answers 1030 and a W350 1020 (e-Manual): both are served
        assert tt.model.name == model and tt.model.model_number == number and emu.state.torque_enabled
        assert tt.rotate_to(1.0) == pytest.approx(1.0, abs=tt.position_tolerance)
        tt.close()
        # the factory Velocity Limit differs: 330 x 0.229 rpm (W210), 200 x 0.229 rpm (W350)
        with pytest.raises(TurntableError, match=rf"Velocity Limit \({limit_rad_s:.3f} rad/s\)"):
            make(emu, profile_velocity=limit_rad_s + 0.05).connect()
        assert make(emu, profile_velocity=limit_rad_s - 0.01).connect() is None


def test_reboot_clears_a_hardware_error_and_sets_the_turntable_up_again(emulator):
    tt = make(emulator)
    tt.connect()
    emulator.inject_hardware_error(0x20)
    with pytest.raises(HardwareFault):
        tt.check_health()
    assert not tt.ready and not emulator.state.torque_enabled
    tt.reboot()
    s = emulator.state
    assert tt.ready and s.torque_enabled and s.hardware_error_status == 0 and s.operating_mode == 3
    assert tt.rotate_to(2.0) == pytest.approx(2.0, abs=tt.position_tolerance)


def test_bad_configuration_is_a_value_error():
    bus = DynamixelBus("/dev/null")
    with pytest.raises(ValueError, match="operating mode 'velocity'"):
        Turntable(bus, mode="velocity")
    with pytest.raises(ValueError, match="profile_velocity must be a positive number"):
        Turntable(bus, profile_velocity=0.0)
    with pytest.raises(ValueError, match="settle_time"):
        Turntable(bus, settle_time=-1.0)
