"""The XM430 emulator judged by outside references: dynamixel-sdk's own primitives (no project driver code)
against the control tables and the Protocol 2.0 page of the ROBOTIS e-Manual, instruction by instruction.

The published tables are transcribed below from the e-Manual pages (docs/en/dxl/x/xm430-w210.md and
xm430-w350.md, docs/en/dxl/protocol2.md), independently of `ct_capture.dynamixel.XM430_CONTROL_TABLE`.
"""
from __future__ import annotations

import time

import pytest

from ct_capture.xm430_emulator import Xm430Emulator

sdk = pytest.importorskip("dynamixel_sdk")

# address, size, access, factory value (None: "-" in the table), published Range (None: none given)
PUBLISHED_XM430 = [
    (0, 2, "R", "model", None), (2, 4, "R", None, None), (6, 1, "R", None, None),
    (7, 1, "RW", 1, (0, 252)), (8, 1, "RW", 1, (0, 7)), (9, 1, "RW", 250, (0, 254)), (10, 1, "RW", 0, (0, 5)),
    (11, 1, "RW", 3, (0, 16)), (12, 1, "RW", 255, None), (13, 1, "RW", 2, (1, 2)),
    (20, 4, "RW", 0, (-1_044_479, 1_044_479)), (24, 4, "RW", 10, (0, 1023)), (31, 1, "RW", 80, (0, 100)),
    (32, 2, "RW", 160, (95, 160)), (34, 2, "RW", 95, (95, 160)), (36, 2, "RW", 885, (0, 885)),
    (38, 2, "RW", 1193, (0, 1193)), (44, 4, "RW", "velocity_limit", (0, 1023)), (48, 4, "RW", 4095, (0, 4095)),
    (52, 4, "RW", 0, (0, 4095)), (60, 1, "RW", 0, (0, 3)), (63, 1, "RW", 52, None),
    (64, 1, "RW", 0, (0, 1)), (65, 1, "RW", 0, (0, 1)), (68, 1, "RW", 2, (0, 2)), (69, 1, "R", 0, None),
    (70, 1, "R", 0, None), (76, 2, "RW", 1920, (0, 16383)), (78, 2, "RW", 100, (0, 16383)),
    (80, 2, "RW", 0, (0, 16383)), (82, 2, "RW", 0, (0, 16383)), (84, 2, "RW", 800, (0, 16383)),
    (88, 2, "RW", 0, (0, 16383)), (90, 2, "RW", 0, (0, 16383)), (98, 1, "RW", 0, (0, 127)),
    (100, 2, "RW", None, None), (102, 2, "RW", None, None), (104, 4, "RW", None, None),
    (108, 4, "RW", 0, (0, 32767)), (112, 4, "RW", 0, (0, 32767)), (116, 4, "RW", None, None),
    (120, 2, "R", None, None), (122, 1, "R", 0, None), (123, 1, "R", 0, None), (124, 2, "R", None, None),
    (126, 2, "R", None, None), (128, 4, "R", None, None), (132, 4, "R", None, None), (136, 4, "R", None, None),
    (140, 4, "R", None, None), (144, 2, "R", None, None), (146, 1, "R", None, None), (147, 1, "R", None, None),
]
MODELS = {"XM430-W210": {"model": 1030, "velocity_limit": 330}, "XM430-W350": {"model": 1020, "velocity_limit": 200}}
RESERVED = [14, 19, 28, 40, 56, 61, 66, 71, 86, 92, 99, 148]  # addresses in no published item
ACCESS, DATA_RANGE, DATA_LENGTH, INSTRUCTION = 7, 4, 5, 2  # error numbers (Protocol 2.0 "Error")


class Link:
    """The SDK's PortHandler + Protocol 2.0 PacketHandler on the emulator's pty."""

    def __init__(self, port: str) -> None:
        class Port(sdk.PortHandler):
            def setPacketTimeout(self, packet_length):  # noqa: N802 - a loaded 2-core host: allow 0.2 s
                super().setPacketTimeout(packet_length)
                self.packet_timeout = max(self.packet_timeout, 200.0)

        self.port = Port(port)
        assert self.port.openPort() and self.port.setBaudRate(57600)
        self.ph = sdk.PacketHandler(2.0)

    def read(self, dxl_id: int, address: int, size: int) -> tuple[int, int, int]:
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[size]
        return fn(self.port, dxl_id, address)

    def write(self, dxl_id: int, address: int, size: int, value: int) -> tuple[int, int]:
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[size]
        return fn(self.port, dxl_id, address, value & ((1 << (8 * size)) - 1))

    def ok_read(self, address: int, size: int, signed: bool = False) -> int:
        value, result, error = self.read(1, address, size)
        assert result == sdk.COMM_SUCCESS and error == 0, (address, self.ph.getTxRxResult(result), error)
        return value - (1 << (8 * size)) if signed and value >= 1 << (8 * size - 1) else value

    def ok_write(self, address: int, size: int, value: int) -> None:
        result, error = self.write(1, address, size, value)
        assert result == sdk.COMM_SUCCESS and error == 0, (address, value, self.ph.getTxRxResult(result), error)

    def close(self) -> None:
        self.port.closePort()


@pytest.fixture(params=list(MODELS))
def link(request):
    with Xm430Emulator(model=request.param) as emu:
        ln = Link(emu.port)
        ln.model = request.param
        ln.emulator = emu
        yield ln
        ln.close()


@pytest.mark.parametrize("name", list(MODELS))
def test_the_drivers_model_constants_are_the_published_ones(name):
    """The driver's own numbers for each model (used to check and convert) against the e-Manual pages."""
    from ct_capture.dynamixel import xm430_model

    m = xm430_model(name)
    assert (m.model_number, m.velocity_limit) == (MODELS[name]["model"], MODELS[name]["velocity_limit"])
    # Velocity Limit / Profile Velocity unit 0.229 rev/min, Profile Acceleration 214.577 rev/min^2,
    # Resolution 4096 pulse/rev, gear ratio and no-load speed (12 V) from the Specifications
    assert (m.velocity_unit_rpm, m.acceleration_unit_rpm2, m.ticks_per_turn) == (0.229, 214.577, 4096)
    assert (m.gear_ratio, m.no_load_speed_rpm) == {"XM430-W210": (212.6, 77.0), "XM430-W350": (353.5, 46.0)}[name]


def test_ping_and_broadcast_ping_answer_the_model_number(link):
    model, result, error = link.ph.ping(link.port, 1)
    assert (model, result, error) == (MODELS[link.model]["model"], sdk.COMM_SUCCESS, 0)
    found, result = link.ph.broadcastPing(link.port)
    assert result == sdk.COMM_SUCCESS and list(found) == [1] and found[1][0] == MODELS[link.model]["model"]
    assert link.ph.ping(link.port, 2)[1] == sdk.COMM_RX_TIMEOUT  # no servo 2: no answer


def test_every_published_item_reads_its_factory_value(link):
    for address, size, _access, default, _range in PUBLISHED_XM430:
        value = link.ok_read(address, size)
        if isinstance(default, str):
            default = MODELS[link.model][default]
        if default is not None:
            assert value == default, (address, value, default)
    assert link.ok_read(6, 1) >= 45  # firmware 45+: Startup Configuration (60) and Backup Ready (147) exist


def test_read_only_items_refuse_writes_with_an_access_error(link):
    for address, size, access, _default, _range in PUBLISHED_XM430:
        if access == "R":
            before = link.ok_read(address, size)
            assert link.write(1, address, size, 1 if before != 1 else 2) == (sdk.COMM_SUCCESS, ACCESS), address
    for address in RESERVED:
        assert link.write(1, address, 1, 0) == (sdk.COMM_SUCCESS, ACCESS), address
    value, result, error = link.read(1, 148, 1)  # past the modelled table (indirect items not modelled)
    assert result == sdk.COMM_SUCCESS and error == ACCESS


def test_eeprom_is_locked_while_torque_is_on(link):
    link.ok_write(64, 1, 1)
    for address, size, access, _default, _range in PUBLISHED_XM430:
        if address < 64 and access == "RW":
            current = link.ok_read(address, size)
            assert link.write(1, address, size, current) == (sdk.COMM_SUCCESS, ACCESS), address
    link.ok_write(64, 1, 0)
    link.ok_write(11, 1, 4)  # torque off: writable again
    assert link.ok_read(11, 1) == 4


def test_values_outside_the_published_range_are_a_data_range_error(link):
    for address, size, access, _default, rng in PUBLISHED_XM430:
        if access != "RW" or rng is None or address in (7, 8, 11, 64):  # id, baud, mode, torque: below
            continue
        lo, hi = rng
        before = link.ok_read(address, size, signed=lo < 0)
        for bad in (lo - 1, hi + 1):
            if (lo < 0 or bad >= 0) and bad < 1 << (8 * size - (1 if lo < 0 else 0)):
                assert link.write(1, address, size, bad) == (sdk.COMM_SUCCESS, DATA_RANGE), (address, bad)
        link.ok_write(address, size, hi)
        link.ok_write(address, size, before)
    assert link.write(1, 7, 1, 253) == (sdk.COMM_SUCCESS, DATA_RANGE)
    assert link.write(1, 64, 1, 2) == (sdk.COMM_SUCCESS, DATA_RANGE)
    assert link.write(1, 11, 1, 17) == (sdk.COMM_SUCCESS, DATA_RANGE)


def test_part_of_an_item_is_a_data_length_error(link):
    assert link.write(1, 116, 2, 100) == (sdk.COMM_SUCCESS, DATA_LENGTH)  # 2 bytes of 4-byte Goal Position
    assert link.write(1, 113, 1, 1) == (sdk.COMM_SUCCESS, DATA_LENGTH)  # inside Profile Velocity


def test_unknown_instruction_and_action_without_reg_write_are_instruction_errors(link):
    rx, result, error = link.ph.txRxPacket(link.port, [0xFF, 0xFF, 0xFD, 0x00, 1, 3, 0, 0x77, 0, 0])
    assert result == sdk.COMM_SUCCESS and error == INSTRUCTION
    # the SDK's action() does not wait for the status packet: receive it with the SDK's rxPacket
    assert link.ph.action(link.port, 1) == sdk.COMM_SUCCESS
    link.port.setPacketTimeout(11)
    rx, result = link.ph.rxPacket(link.port, False)
    assert result == sdk.COMM_SUCCESS and rx[4] == 1 and rx[8] == INSTRUCTION  # "Action without Reg Write"


def test_reg_write_waits_for_action(link):
    assert link.ph.regWriteTxRx(link.port, 1, 65, 1, [1]) == (sdk.COMM_SUCCESS, 0)
    assert link.ok_read(69, 1) == 1 and link.ok_read(65, 1) == 0  # registered, not executed
    assert link.ph.action(link.port, 1) == sdk.COMM_SUCCESS
    time.sleep(0.05)
    assert link.ok_read(65, 1) == 1 and link.ok_read(69, 1) == 0
    # broadcast action runs a registered write too
    assert link.ph.regWriteTxRx(link.port, 1, 65, 1, [0]) == (sdk.COMM_SUCCESS, 0)
    assert link.ph.action(link.port, sdk.BROADCAST_ID) == sdk.COMM_SUCCESS
    time.sleep(0.05)
    assert link.ok_read(65, 1) == 0 and link.ok_read(69, 1) == 0


def test_broadcast_write_is_executed_without_a_status_packet(link):
    assert link.ph.write4ByteTxOnly(link.port, sdk.BROADCAST_ID, 112, 123) == sdk.COMM_SUCCESS
    time.sleep(0.05)
    assert link.emulator.state.packets_answered == 0
    assert link.ok_read(112, 4) == 123


def test_status_return_level_1_answers_only_ping_and_read(link):
    link.ok_write(68, 1, 1)
    assert link.write(1, 112, 4, 55)[0] == sdk.COMM_RX_TIMEOUT  # executed, not answered
    assert link.ok_read(112, 4) == 55
    assert link.ph.ping(link.port, 1)[1] == sdk.COMM_SUCCESS
    link.write(1, 68, 1, 0)
    assert link.read(1, 112, 4)[1] == sdk.COMM_RX_TIMEOUT  # level 0: ping only
    assert link.ph.ping(link.port, 1)[1] == sdk.COMM_SUCCESS


def test_factory_reset_options(link):
    link.ok_write(9, 1, 10)
    link.write(1, 7, 1, 5)  # id 5 now (whichever id its status packet carries)
    assert link.ph.ping(link.port, 5)[1] == sdk.COMM_SUCCESS
    assert link.ph.factoryReset(link.port, 5, 0x02) == (sdk.COMM_SUCCESS, 0)  # all except id and baud
    assert link.ph.read1ByteTxRx(link.port, 5, 9)[0] == 250  # return delay back to its factory value
    link.ph.write1ByteTxRx(link.port, 5, 9, 10)
    assert link.ph.factoryReset(link.port, sdk.BROADCAST_ID, 0xFF)[0] == sdk.COMM_SUCCESS
    time.sleep(0.05)
    assert link.ph.read1ByteTxRx(link.port, 5, 9)[0] == 10  # broadcast "reset all": not executed (fw 42+)
    assert link.ph.factoryReset(link.port, 5, 0x01) == (sdk.COMM_SUCCESS, 0)  # all except id
    assert link.ph.read1ByteTxRx(link.port, 5, 9)[0] == 250
    assert link.ph.factoryReset(link.port, 5, 0xFF) == (sdk.COMM_SUCCESS, 0)  # all: id back to 1
    assert link.ph.ping(link.port, 1)[1] == sdk.COMM_SUCCESS and link.ph.ping(link.port, 5)[1] != sdk.COMM_SUCCESS


def test_reboot_clears_a_hardware_error_and_resets_ram(link):
    link.ok_write(65, 1, 1)
    link.ok_write(64, 1, 1)
    link.emulator.inject_hardware_error(0x20)
    value, result, error = link.read(1, 70, 1)
    assert result == sdk.COMM_SUCCESS and value == 0x20 and error & 0x80  # alert bit in every status
    assert link.read(1, 64, 1)[0] == 0  # torque went off with the overload (Shutdown 52 has bit 5)
    assert link.write(1, 64, 1, 1) == (sdk.COMM_SUCCESS, 0x80 | 1)  # result fail: no torque until reboot
    assert link.ph.reboot(link.port, 1) == (sdk.COMM_SUCCESS, 0x80)  # answered before the reboot
    assert link.ok_read(70, 1) == 0 and link.ok_read(65, 1) == 0 and link.ok_read(64, 1) == 0


def test_group_sync_read_and_write(link):
    writer = sdk.GroupSyncWrite(link.port, link.ph, 112, 4)
    assert writer.addParam(1, [0x10, 0x01, 0, 0])
    assert writer.txPacket() == sdk.COMM_SUCCESS
    reader = sdk.GroupSyncRead(link.port, link.ph, 108, 8)
    assert reader.addParam(1)
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    assert reader.isAvailable(1, 112, 4) and reader.getData(1, 112, 4) == 0x110


def test_group_bulk_read_and_write(link):
    writer = sdk.GroupBulkWrite(link.port, link.ph)
    assert writer.addParam(1, 108, 4, [7, 0, 0, 0])
    assert writer.addParam(2, 65, 1, [1])  # another servo's part is not ours
    assert writer.txPacket() == sdk.COMM_SUCCESS
    time.sleep(0.05)
    reader = sdk.GroupBulkRead(link.port, link.ph)
    assert reader.addParam(1, 108, 4)
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    assert reader.isAvailable(1, 108, 4) and reader.getData(1, 108, 4) == 7
    assert link.ok_read(65, 1) == 0


def test_unstuffed_header_in_the_parameters_resynchronises_the_receiver(link):
    """e-Manual, Processing Order of Reception: FF FF FD is a header unless followed by the stuffing FD.

    dynamixel-sdk 4.1.0 sends this parameter run unstuffed: a servo drops the packet (no answer, nothing
    written); the stuffed packet is executed.
    """
    link.ok_write(11, 1, 4)  # extended position: Goal Position -131073 = FF FF FD FF is in range
    link.ok_write(64, 1, 1)
    before = link.emulator.state.goal_position
    raw = [0xFF, 0xFF, 0xFD, 0x00, 1, 9, 0, 0x03, 116, 0, 0xFF, 0xFF, 0xFD, 0xFF, 0, 0]
    link.port.clearPort()
    # unstuffed on the wire, as 4.1.0's txPacket sends it
    crc = link.ph.updateCRC(0, raw, 14)
    link.port.writePort(raw[:14] + [crc & 0xFF, crc >> 8])
    time.sleep(0.1)
    assert link.emulator.state.goal_position == before and link.port.ser.in_waiting == 0
    # stuffed (the bytes of the fixed handler)
    stuffed = link.ph.addStuffing(list(raw))
    crc = link.ph.updateCRC(0, stuffed, len(stuffed) - 2)
    link.port.writePort(stuffed[:-2] + [crc & 0xFF, crc >> 8])
    time.sleep(0.1)
    assert link.emulator.state.goal_position == -131073
