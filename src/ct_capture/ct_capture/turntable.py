"""The turntable: an XM430 servo turning the object plate, in radians, ROS-free.

Angles are the plate's angle about the turntable axis in radians: servo ticks (4096 per turn, 0.088 deg
per tick) minus `zero_offset`. In `position` mode the servo only moves within one turn (Goal Position
0..4095) and never crosses its 0/4095 seam, so a goal is an angle in [0, 2 pi) and the plate takes the
one valid way inside that range (from 330 deg to 0 deg it turns back 330 deg). In `extended_position`
mode angles are absolute over about +-256 turns (the turn count is lost at power cycle) and every goal
is reached the direct way.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from ct_capture.dynamixel import (
    EXTENDED_POSITION_LIMIT,
    OPERATING_MODES,
    TICKS_PER_TURN,
    XM430_MODELS,
    DynamixelError,
    MotionState,
    ServoBus,
    Xm430,
    Xm430Model,
    acceleration_units_to_rad_s2,
    describe_hardware_error,
    rad_s2_to_acceleration_units,
    rad_s_to_velocity_units,
    supported_models,
    velocity_units_to_rad_s,
)

TWO_PI = 2.0 * math.pi
RAD_PER_TICK = TWO_PI / TICKS_PER_TURN


class TurntableError(RuntimeError):
    """The turntable could not do what was asked (communication, hardware error, timeout)."""


class HardwareFault(TurntableError):
    """The servo reports a hardware error (Hardware Error Status bits, decoded in the message)."""

    def __init__(self, message: str, bits: int) -> None:
        super().__init__(message)
        self.bits = bits


class RotationCanceled(TurntableError):
    """A rotation was canceled; the plate stopped at `angle` (radians)."""

    def __init__(self, angle: float) -> None:
        super().__init__(f"rotation canceled; stopped at {angle:.4f} rad")
        self.angle = angle


class Turntable:
    """An XM430 turntable: connect, rotate to an angle (radians), read angle/velocity, torque off on faults."""

    def __init__(self, bus: ServoBus, servo_id: int = 1, mode: str = "position", profile_velocity: float = 3.0,
                 profile_acceleration: float = 10.0, position_tolerance: float = 0.01, settle_time: float = 0.1,
                 zero_offset: float = 0.0, rotate_timeout: float = 10.0, poll_period: float = 0.01,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        if mode not in OPERATING_MODES:
            raise ValueError(f"operating mode {mode!r} is not one of {sorted(OPERATING_MODES)}")
        for name, value in (("profile_velocity", profile_velocity), ("profile_acceleration", profile_acceleration),
                            ("position_tolerance", position_tolerance), ("rotate_timeout", rotate_timeout),
                            ("poll_period", poll_period)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if not (math.isfinite(settle_time) and settle_time >= 0):
            raise ValueError(f"settle_time must be >= 0 seconds, got {settle_time}")
        if not math.isfinite(zero_offset):
            raise ValueError(f"zero_offset must be finite, got {zero_offset}")
        if rad_s_to_velocity_units(profile_velocity) < 1:
            raise ValueError(f"profile_velocity {profile_velocity} rad/s is below the servo's unit (0.024 rad/s)")
        if rad_s2_to_acceleration_units(profile_acceleration) < 1:
            raise ValueError(f"profile_acceleration {profile_acceleration} rad/s^2 is below the servo's unit "
                             f"(0.375 rad/s^2)")
        self.bus = bus
        self.servo = Xm430(bus, servo_id)
        self.mode = mode
        self.profile_velocity = profile_velocity
        self.profile_acceleration = profile_acceleration
        self.position_tolerance = position_tolerance
        self.settle_time = settle_time
        self.zero_offset = zero_offset
        self.rotate_timeout = rotate_timeout
        self.poll_period = poll_period
        self._clock = clock
        self._sleep = sleep
        self.ready = False  # configured with torque on; False after any fault until the next connect()
        self.connected = False  # the servo answered the last transaction (False after communication errors)
        self.last_fault = ""
        self.model: Xm430Model | None = None  # what the servo said it is at the last connect
        self._setup_lock = threading.RLock()  # connect() and fault handling, from any thread
        self._generation = 0  # successful connects so far

    # -- angles -----------------------------------------------------------------------------------------

    @property
    def angle_range(self) -> tuple[float, float]:
        """Valid goal angles (radians) of the mode: [lo, hi) in position mode, [lo, hi] extended."""
        if self.mode == "position":
            return 0.0, TWO_PI
        return (-EXTENDED_POSITION_LIMIT * RAD_PER_TICK - self.zero_offset,
                EXTENDED_POSITION_LIMIT * RAD_PER_TICK - self.zero_offset)

    def check_angle(self, angle: float) -> None:
        """ValueError naming the angle and the mode's range if the plate cannot be sent there."""
        lo, hi = self.angle_range
        ok = math.isfinite(angle) and (lo - 1e-9 <= angle < hi if self.mode == "position" else lo <= angle <= hi)
        if not ok:
            bracket = ")" if self.mode == "position" else "]"
            raise ValueError(f"angle {angle} rad is outside the {self.mode} mode range "
                             f"[{lo:.4f}, {hi:.4f}{bracket} rad")

    def angle_to_ticks(self, angle: float) -> int:
        """Goal Position ticks for a plate angle in radians (checked against the mode's range)."""
        self.check_angle(angle)
        servo_angle = angle + self.zero_offset
        if self.mode == "position":
            return int(round((servo_angle % TWO_PI) / RAD_PER_TICK)) % TICKS_PER_TURN
        return int(round(servo_angle / RAD_PER_TICK))

    def ticks_to_angle(self, ticks: int | float) -> float:
        """Plate angle in radians for Present Position ticks ([0, 2 pi) in position mode)."""
        angle = ticks * RAD_PER_TICK - self.zero_offset
        return angle % TWO_PI if self.mode == "position" else angle

    # -- connection -------------------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the bus, ping and check the model, then torque off -> mode and profile -> torque on."""
        with self._setup_lock:
            self._connect()
            self._generation += 1

    def _connect(self) -> None:
        self.ready = False
        try:
            if not self.connected:
                self.bus.close()  # after a communication fault: a fresh handle (a replugged USB adapter)
            self.bus.open()
            model_number = self.servo.ping()
            self.connected = True
            self.model = XM430_MODELS.get(model_number)
            if self.model is None:
                raise TurntableError(f"servo id {self.servo.servo_id} on {self.bus.port} is model {model_number}, "
                                     f"not a supported XM430; supported: {supported_models()}")
            self._check_hardware_error()
            self.servo.set_torque(False)  # EEPROM (Operating Mode) is writable only with torque off
            self.servo.set_operating_mode(OPERATING_MODES[self.mode])
            limit = self.servo.read_field("velocity_limit")
            velocity_units = rad_s_to_velocity_units(self.profile_velocity)
            if velocity_units > limit:
                raise TurntableError(
                    f"profile_velocity {self.profile_velocity} rad/s exceeds the servo's Velocity Limit "
                    f"({velocity_units_to_rad_s(limit):.3f} rad/s)")
            self.servo.set_profile(velocity_units, rad_s2_to_acceleration_units(self.profile_acceleration))
            self.servo.set_torque(True)
        except DynamixelError as exc:
            raise TurntableError(self._fault(f"cannot set up the turntable: {exc}", exc)) from exc
        except TurntableError as exc:
            self._fault(str(exc))
            raise
        self.ready = True
        self.last_fault = ""

    def reboot(self, timeout: float = 3.0) -> None:
        """Reboot the servo (clears Hardware Error Status, RAM to defaults), then connect() again.

        TurntableError if the servo does not answer; HardwareFault if the error is still there after the
        reboot (a real overload or overheating that has not gone away).
        """
        with self._setup_lock:
            try:
                if not self.connected:
                    self.bus.close()
                self.bus.open()
                self.servo.reboot()
            except DynamixelError as exc:
                raise TurntableError(self._fault(f"cannot reboot the turntable servo: {exc}", exc)) from exc
            self.ready = False
            deadline = self._clock() + timeout
            while True:  # the servo answers the reboot, then boots: wait until it answers a ping again
                try:
                    self.servo.ping()
                    break
                except DynamixelError as exc:
                    if self._clock() > deadline:
                        raise TurntableError(self._fault(f"the turntable servo did not come back within "
                                                         f"{timeout:.1f} s of its reboot: {exc}", exc)) from exc
                    self._sleep(self.poll_period)
            self.connect()

    def close(self) -> None:
        """Torque off (best effort) and close the port."""
        try:
            self.servo.set_torque(False)
        except DynamixelError:
            pass
        finally:
            self.ready = False
            self.connected = False
            self.bus.close()

    def torque_off(self) -> bool:
        """Torque off; True if the servo confirmed it."""
        try:
            self.servo.set_torque(False)
            return True
        except DynamixelError:
            return False

    # -- state ------------------------------------------------------------------------------------------

    def angle(self) -> float:
        """Present plate angle, radians."""
        return self.ticks_to_angle(self.servo.present_position())

    def velocity(self) -> float:
        """Present plate angular velocity, rad/s."""
        return velocity_units_to_rad_s(self.servo.present_velocity())

    def state(self) -> tuple[float, float, bool]:
        """(angle rad, velocity rad/s, moving) from one bus read; faults raise TurntableError, torque off.

        A hardware error raises once (when it turns the ready turntable off); afterwards the state is
        still returned, so the plate's angle stays observable while the servo reports the error.
        """
        try:
            m = self.servo.motion_state()
            if m.alert and self.ready:  # the status packet says Hardware Error Status is set
                self._check_hardware_error()
        except HardwareFault as exc:
            self._fault(str(exc))
            raise
        except DynamixelError as exc:
            raise TurntableError(self._fault(f"turntable communication failed: {exc}", exc)) from exc
        return self.ticks_to_angle(m.position), velocity_units_to_rad_s(m.velocity), m.moving

    def hardware_error(self) -> int:
        """Hardware Error Status bits (0: none)."""
        return self.servo.hardware_error_status()

    def check_health(self) -> None:
        """Poll Hardware Error Status; HardwareFault (torque off) if set, TurntableError if the bus fails."""
        try:
            self._check_hardware_error()
        except HardwareFault as exc:
            self._fault(str(exc))
            raise
        except DynamixelError as exc:
            raise TurntableError(self._fault(f"turntable communication failed: {exc}", exc)) from exc

    # -- motion -----------------------------------------------------------------------------------------

    def rotate_to(self, angle: float, timeout: float | None = None,
                  feedback_cb: Callable[[float, bool], None] | None = None,
                  should_cancel: Callable[[], bool] | None = None) -> float:
        """Turn the plate to `angle` (radians); returns the settled angle.

        Done when the servo has stopped within `position_tolerance` for `settle_time` seconds. Raises
        ValueError (out of range), RotationCanceled (stopped where it was), TurntableError (timeout or
        communication failure after retries; torque off) or HardwareFault (decoded bits; torque off).
        """
        self.check_angle(angle)
        timeout = self.rotate_timeout if timeout is None or timeout <= 0 else timeout
        if not self.ready:
            self.connect()
        goal = self.angle_to_ticks(angle)
        start = self._clock()
        settled_since: float | None = None
        try:
            self.servo.set_goal_position(goal)
            while True:
                m = self.servo.motion_state()
                if m.alert:
                    self._check_hardware_error()
                if not self.ready:  # a fault seen by another poll (joint states, health) turned torque off
                    raise TurntableError(self.last_fault or f"turntable faulted while rotating to {angle:.4f} rad")
                now = self._clock()
                current = self.ticks_to_angle(m.position)
                if feedback_cb is not None:
                    feedback_cb(current, m.moving)
                if should_cancel is not None and should_cancel():
                    raise RotationCanceled(self._stop(m))
                within = abs(m.position - goal) * RAD_PER_TICK <= self.position_tolerance
                if within and not m.moving:
                    settled_since = now if settled_since is None else settled_since
                    if now - settled_since >= self.settle_time:
                        return current
                else:
                    settled_since = None
                if now - start > timeout:
                    self._stop(m)
                    raise TurntableError(self._fault(f"turntable did not reach {angle:.4f} rad within "
                                                     f"{timeout:.1f} s (at {current:.4f} rad, moving={m.moving}); "
                                                     "torque off"))
                self._sleep(self.poll_period)
        except HardwareFault as exc:
            self._fault(str(exc))
            raise
        except DynamixelError as exc:
            raise TurntableError(self._fault(f"turntable communication failed while rotating to {angle:.4f} rad: "
                                             f"{exc}", exc)) from exc

    def _stop(self, m: MotionState) -> float:
        """Stop smoothly: goal = where the profile deceleration brings the plate to rest; returns the angle."""
        accel_ticks = acceleration_units_to_rad_s2(rad_s2_to_acceleration_units(self.profile_acceleration)) \
            / RAD_PER_TICK
        v_ticks = velocity_units_to_rad_s(m.velocity) / RAD_PER_TICK
        stop = m.position + math.copysign(v_ticks * v_ticks / (2 * accel_ticks), v_ticks)
        if self.mode == "position":
            stop = min(TICKS_PER_TURN - 1, max(0, stop))
        else:
            stop = min(EXTENDED_POSITION_LIMIT, max(-EXTENDED_POSITION_LIMIT, stop))
        self.servo.set_goal_position(int(round(stop)))
        deadline = self._clock() + max(1.0, 2 * abs(v_ticks) / accel_ticks)
        while self._clock() < deadline:
            m = self.servo.motion_state()
            if not m.moving:
                break
            self._sleep(self.poll_period)
        return self.ticks_to_angle(m.position)

    def _check_hardware_error(self) -> None:
        bits = self.servo.hardware_error_status()
        if bits:
            raise HardwareFault(f"servo id {self.servo.servo_id} on {self.bus.port} reports a hardware error: "
                                f"{describe_hardware_error(bits)}; torque off (power-cycle or reboot the servo)",
                                bits)

    def _fault(self, message: str, error: DynamixelError | None = None) -> str:
        """Record a fault and try to turn torque off (the bus may be gone: then the servo is unreachable).

        Polls on other threads see a fault too, and their torque-off retries can outlast an unplug: one
        that would land after a reconnect belongs to the old connection and is dropped, or it would turn
        off the torque the reconnect just turned on. Returns `message`.
        """
        generation = self._generation
        with self._setup_lock:
            if generation != self._generation:
                return message
            self.last_fault = message
            self.ready = False
            if error is not None and error.communication:
                self.connected = False
            self.torque_off()
        return message
