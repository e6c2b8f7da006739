"""The XM430 emulator against the Protocol 2.0 spec: packets, control table, motion, faults."""
from __future__ import annotations

import math
import os
import select
import time

import pytest

from ct_capture.xm430_emulator import (
    ERR_ACCESS,
    ERR_CRC,
    ERR_DATA_LIMIT,
    ERR_INSTRUCTION,
    ERR_RESULT_FAIL,
    INST_PING,
    INST_READ,
    INST_REBOOT,
    INST_SYNC_READ,
    INST_SYNC_WRITE,
    INST_WRITE,
    ParsedPacket,
    Xm430Emulator,
    _plan,
    crc16,
    make_packet,
    parse_packets,
    status_packet,
    stuff,
    unstuff,
)

# Example packets from the ROBOTIS Protocol 2.0 e-manual (id 1).
PING = bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")
PING_STATUS_XM = bytes.fromhex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")  # model 1030, firmware 0x26
READ_PRESENT_POSITION = bytes.fromhex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
WRITE_GOAL_512 = bytes.fromhex("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")


def u32(v: int) -> bytes:
    return int(v).to_bytes(4, "little", signed=True)


def ask(emu: Xm430Emulator, instruction: int, params: bytes = b"", servo_id: int = 1) -> tuple[int, bytes]:
    """Send one packet through the parser and handler; returns (error byte, params) of the status."""
    buffer = bytearray(make_packet(servo_id, instruction, params))
    (packet,) = parse_packets(buffer)
    reply = bytearray(emu.handle(packet))
    (status,) = parse_packets(reply)
    assert status.instruction == 0x55
    return status.params[0], status.params[1:]


def read(emu: Xm430Emulator, address: int, size: int) -> int:
    err, data = ask(emu, INST_READ, address.to_bytes(2, "little") + size.to_bytes(2, "little"))
    assert err & 0x7F == 0
    return int.from_bytes(data, "little", signed=size == 4)


def write(emu: Xm430Emulator, address: int, data: bytes) -> int:
    err, _ = ask(emu, INST_WRITE, address.to_bytes(2, "little") + data)
    return err


@pytest.mark.parametrize("packet", [PING, PING_STATUS_XM, READ_PRESENT_POSITION, WRITE_GOAL_512])
def test_crc_matches_robotis_examples(packet):
    assert crc16(packet[:-2]) == int.from_bytes(packet[-2:], "little")


def test_crc_matches_the_sdk_table():
    from dynamixel_sdk import PacketHandler

    ph = PacketHandler(2.0)
    for data in (b"\xff\xff\xfd\x00\x01\x07\x00\x02\x84\x00\x04\x00", bytes(range(200)), b"\x00"):
        assert crc16(data) == ph.updateCRC(0, list(data), len(data))


def test_make_packet_reproduces_examples():
    assert make_packet(1, INST_PING) == PING
    assert make_packet(1, INST_READ, bytes([0x84, 0, 4, 0])) == READ_PRESENT_POSITION
    assert make_packet(1, INST_WRITE, bytes([0x74, 0, 0, 2, 0, 0])) == WRITE_GOAL_512
    assert status_packet(1, 0, bytes([0x06, 0x04, 0x26])) == PING_STATUS_XM


def test_byte_stuffing_round_trip_and_length():
    body = bytes([0x03, 0xFF, 0xFF, 0xFD, 0x01, 0xFF, 0xFF, 0xFD])
    assert stuff(body) == bytes([0x03, 0xFF, 0xFF, 0xFD, 0xFD, 0x01, 0xFF, 0xFF, 0xFD, 0xFD])
    assert unstuff(stuff(body)) == body
    packet = make_packet(1, INST_WRITE, bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00]))
    assert int.from_bytes(packet[5:7], "little") == len(packet) - 7  # length counts the stuffed byte
    (parsed,) = parse_packets(bytearray(b"\x00\x12" + packet))  # garbage before the header is dropped
    assert parsed.crc_ok and parsed.params == bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00])


def test_ping_read_write_and_errors():
    emu = Xm430Emulator(initial_position=1000)
    err, data = ask(emu, INST_PING)
    assert err == 0 and int.from_bytes(data[:2], "little") == 1030  # XM430-W210 by default
    assert read(emu, 132, 4) == 1000
    assert read(emu, 11, 1) == 3 and read(emu, 7, 1) == 1 and read(emu, 8, 1) == 1  # position, id 1, 57600
    assert write(emu, 108, u32(20)) == 0 and read(emu, 108, 4) == 20
    assert write(emu, 132, u32(5)) == ERR_ACCESS  # Present Position is read-only
    assert write(emu, 14, b"\x00") == ERR_ACCESS  # reserved address
    assert write(emu, 116, u32(5000)) == ERR_DATA_LIMIT  # position mode: 0..4095
    assert ask(emu, 0x77)[0] == ERR_INSTRUCTION
    bad = bytearray(make_packet(1, INST_PING))
    bad[-1] ^= 0xFF
    (packet,) = parse_packets(bad)
    (status,) = parse_packets(bytearray(emu.handle(packet)))
    assert status.params[0] == ERR_CRC
    assert emu.handle(ParsedPacket(7, INST_PING, b"", True)) == b""  # another id: silence


def test_eeprom_refused_while_torque_on():
    emu = Xm430Emulator()
    assert write(emu, 11, b"\x04") == 0  # torque off: Operating Mode writable
    assert write(emu, 64, b"\x01") == 0
    assert write(emu, 11, b"\x03") == ERR_ACCESS
    assert write(emu, 20, u32(100)) == ERR_ACCESS  # Homing Offset is EEPROM too
    assert read(emu, 11, 1) == 4
    assert write(emu, 64, b"\x00") == 0 and write(emu, 11, b"\x03") == 0


def test_sync_write_and_sync_read():
    emu = Xm430Emulator(servo_id=3)
    params = (112).to_bytes(2, "little") + (4).to_bytes(2, "little") + bytes([2]) + u32(11) + bytes([3]) + u32(77)
    (packet,) = parse_packets(bytearray(make_packet(0xFE, INST_SYNC_WRITE, params)))
    assert emu.handle(packet) == b""  # no status for sync write
    (packet,) = parse_packets(bytearray(make_packet(0xFE, INST_SYNC_READ, (112).to_bytes(2, "little")
                                                    + (4).to_bytes(2, "little") + bytes([1, 3]))))
    (status,) = parse_packets(bytearray(emu.handle(packet)))
    assert status.servo_id == 3 and int.from_bytes(status.params[1:], "little") == 77


def test_trapezoid_plan_matches_closed_form():
    # 1000 ticks, vmax 2000 ticks/s, a 10000 ticks/s^2: ramps 0.2 s each (400 ticks), cruise 0.3 s
    segments = _plan(0.0, 0.0, 1000.0, 2000.0, 10000.0)
    assert [round(d, 6) for d, _ in segments] == [0.2, 0.3, 0.2]
    # short move: triangular, peak sqrt(a d) -> t = 2 sqrt(d / a)
    total = sum(d for d, _ in _plan(0.0, 0.0, 100.0, 2000.0, 10000.0))
    assert total == pytest.approx(2 * math.sqrt(100 / 10000))
    # moving away from the target: brake first, then come back; ends at rest on target
    x, v = 0.0, -500.0
    for d, a in _plan(0.0, -500.0, 300.0, 2000.0, 10000.0):
        x, v = x + v * d + 0.5 * a * d * d, v + a * d
    assert x == pytest.approx(300.0) and v == pytest.approx(0.0, abs=1e-9)


def test_motion_follows_profile_in_real_time():
    emu = Xm430Emulator(initial_position=0)
    # 30 rpm (131 x 0.229) and 8583 rev/min^2 (40 x 214.577) over 1024 ticks (a quarter turn)
    assert write(emu, 112, u32(131)) == 0 and write(emu, 108, u32(40)) == 0 and write(emu, 64, b"\x01") == 0
    vmax = 131 * 0.229 / 60 * 4096  # ticks/s
    amax = 40 * 214.577 / 3600 * 4096  # ticks/s^2
    ramp = vmax / amax
    assert vmax * ramp < 1024  # trapezoid, not triangle
    expected = 2 * ramp + (1024 - vmax * ramp) / vmax
    start = time.monotonic()
    assert write(emu, 116, u32(1024)) == 0
    assert read(emu, 122, 1) == 1
    time.sleep(ramp + 0.05)  # cruising: Present Velocity is the profile velocity
    assert read(emu, 128, 4) == pytest.approx(131, abs=2)
    while read(emu, 122, 1):
        time.sleep(0.005)
        assert time.monotonic() - start < 3 * expected
    elapsed = time.monotonic() - start
    assert elapsed == pytest.approx(expected, rel=0.15, abs=0.03)
    assert read(emu, 132, 4) == 1024 and read(emu, 128, 4) == 0


def test_extended_mode_goes_beyond_one_turn_and_position_mode_wraps():
    emu = Xm430Emulator()
    assert write(emu, 11, b"\x04") == 0 and write(emu, 64, b"\x01") == 0
    assert write(emu, 116, u32(-5000)) == 0
    while read(emu, 122, 1):
        time.sleep(0.01)
    assert read(emu, 132, 4) == -5000
    assert write(emu, 116, u32(1_048_576)) == ERR_DATA_LIMIT
    # back to position mode: Present Position is within one turn again
    assert write(emu, 64, b"\x00") == 0 and write(emu, 11, b"\x03") == 0
    assert read(emu, 132, 4) == -5000 % 4096


def test_hardware_error_turns_torque_off_and_sets_alert():
    emu = Xm430Emulator()
    assert write(emu, 64, b"\x01") == 0 and write(emu, 112, u32(50)) == 0 and write(emu, 116, u32(3000)) == 0
    emu.inject_hardware_error(0x20)  # overload
    state = emu.state
    assert not state.torque_enabled and not state.moving and state.hardware_error_status == 0x20
    err, _ = ask(emu, INST_PING)
    assert err & 0x80  # alert bit in every status packet
    assert read(emu, 70, 1) == 0x20
    assert write(emu, 64, b"\x01") & 0x7F == ERR_RESULT_FAIL  # no torque until reboot
    ask(emu, INST_REBOOT)
    assert read(emu, 70, 1) == 0 and write(emu, 64, b"\x01") == 0


def test_input_voltage_error_alerts_but_keeps_torque():
    emu = Xm430Emulator()
    write(emu, 64, b"\x01")
    emu.inject_hardware_error(0x01)  # not in the default Shutdown bits
    assert emu.state.torque_enabled and emu.state.hardware_error_status == 0x01


def _transact(master: int, packet: bytes, timeout: float = 0.5) -> bytes:
    os.write(master, packet)
    got = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.02)
        if ready:
            got += os.read(master, 256)
            if len(got) >= 11 and len(got) >= 7 + int.from_bytes(got[5:7], "little"):
                break
    return got


def test_answers_on_the_pty_and_unplug_stops_answers():
    import termios
    import tty

    with Xm430Emulator(check_baud=False) as emu:
        # act as the driver: open the slave side raw and talk to the emulator behind it
        fd = os.open(emu.port, os.O_RDWR | os.O_NOCTTY)
        try:
            tty.setraw(fd)
            termios.tcflush(fd, termios.TCIOFLUSH)
            assert _transact(fd, PING)[7:11] == bytes([0x55, 0x00, 0x06, 0x04])  # model 1030
            emu.unplug()
            assert _transact(fd, PING, timeout=0.2) == b""
            emu.replug()
            assert _transact(fd, PING)[7:11] == bytes([0x55, 0x00, 0x06, 0x04])
            emu.latency = 0.1
            start = time.monotonic()
            assert _transact(fd, PING)[7:8] == b"\x55"
            assert time.monotonic() - start >= 0.1
        finally:
            os.close(fd)


def test_standalone_prints_port_and_writes_port_file(processes, tmp_path):
    import sys

    port_file = tmp_path / "port"
    link = tmp_path / "ttyDXL"
    proc = processes.start([sys.executable, "-m", "ct_capture.xm430_emulator", "--port-file", str(port_file),
                            "--link", str(link)], name="emulator")
    m = processes.wait_for_output(proc, r"on (/dev/\S+)")
    assert port_file.read_text().strip() == m.group(1)
    assert os.path.realpath(link) == m.group(1)
    assert processes.stop(proc) == 0
    assert not link.exists()


def test_standalone_control_socket_model_faults_and_vanish(processes, tmp_path):
    """The CLI a test process drives without sharing its GIL: model, state, faults, latency, vanish."""
    import sys

    from ct_capture.dynamixel import DynamixelBus, DynamixelError, Xm430
    from ct_capture.xm430_emulator import EmulatorControl

    sock, link = tmp_path / "ctl.sock", tmp_path / "ttyDXL"
    proc = processes.start([sys.executable, "-m", "ct_capture.xm430_emulator", "--model", "W350", "--control",
                            str(sock), "--link", str(link), "--initial-position", "1234"], name="emulator")
    processes.wait_for_output(proc, r"XM430 emulator \(XM430-W350, id 1, 57600 baud\) on /dev/\S+ -> .*, control ")
    ctl = EmulatorControl(sock, port=str(link))
    bus = DynamixelBus(str(link), retries=0)
    bus.open()
    servo = Xm430(bus, 1)
    assert servo.ping() == 1020 and servo.read_field("velocity_limit") == 200  # the W350's own table
    assert ctl.state.position == 1234 and ctl.state.packets_received == 2
    ctl.inject_hardware_error(0x20)
    assert servo.hardware_error_status() == 0x20 and ctl.state.hardware_error_status == 0x20
    ctl.set_latency(0.3)
    with pytest.raises(DynamixelError, match="no status packet"):
        servo.present_position()
    ctl.set_latency(0)
    time.sleep(0.4)  # the late answer goes out before the next instruction
    with pytest.raises(RuntimeError, match="unknown command 'explode'"):
        ctl.command("explode")
    ctl.vanish()
    assert not link.exists() and not ctl.state.plugged
    with pytest.raises(DynamixelError, match="port error"):
        servo.present_position()
    bus.close()
    port = ctl.reappear()
    assert os.path.realpath(link) == port
    bus.open()
    assert servo.ping() == 1020 and not servo.torque_enabled()  # power came back with the new adapter
    bus.close()
    assert processes.stop(proc) == 0 and not sock.exists() and not link.exists()


def test_standalone_refuses_an_unsupported_model(processes):
    import sys

    proc = processes.start([sys.executable, "-m", "ct_capture.xm430_emulator", "--model", "XL430-W250"],
                           name="emulator")
    assert proc.wait(20) == 2
    assert "servo model 'XL430-W250' is not supported; supported: XM430-W210 (1030), XM430-W350 (1020)" \
        in processes.output(proc)


def test_homing_offset_and_turning_by_hand():
    emu = Xm430Emulator(initial_position=500)
    assert write(emu, 20, u32(100)) == 0  # Homing Offset shifts Present Position
    assert read(emu, 132, 4) == 600
    emu.turn_by_hand(-50)
    assert read(emu, 132, 4) == 550
    write(emu, 64, b"\x01")
    assert read(emu, 116, 4) == 550  # torque on: Goal Position = Present Position, no jump
    with pytest.raises(RuntimeError, match="holds its position"):
        emu.turn_by_hand(10)
