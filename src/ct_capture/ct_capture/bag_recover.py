"""`ct-bag-recover BAG`: rebuild a scan bag whose writer was killed (like `ros2 bag reindex`).

A hard kill of the scanner (SIGKILL, power loss) leaves the MCAP file without its summary, indexes
and footer, and no metadata.yaml, so no reader of the suite opens it. This reads the file record by
record as far as it is intact (complete chunks, and the complete records at the start of a chunk cut
short), and writes every complete message into a new scan bag beside the original,
`BAG.recovered/`, with summary, indexes and metadata.yaml; `ct.status` is `interrupted` and
`ct.complete_views` lists the views it holds. The original is never changed, and an existing
`BAG.recovered` is never overwritten. ROS-free.
"""
from __future__ import annotations

import argparse
import json
import shutil
import struct
import sys
from binascii import crc32
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import parse_qos

from ct_capture.bag import DEFAULT_QUEUE_BYTES, SCAN_VIEW_TYPE, ScanBagError, ScanBagWriter, decode_cdr
from ct_capture.topics import COLOR_TOPIC, VIEWS_TOPIC
from ct_mesh.commands import run_command
from ct_ros.resources import typestore
from ct_ros.rosbag2_format import QOS_KEY

if sys.version_info >= (3, 14):
    from compression import zstd
else:
    from backports import zstd

MAGIC = b"\x89MCAP0\r\n"
# MCAP record opcodes (mcap.dev specification).
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 0x02, 0x03, 0x04, 0x05, 0x06, 0x0F
RECOVERED_SUFFIX = ".recovered"
# custom_data key listing the view indices a recovered bag holds (JSON list).
COMPLETE_VIEWS_KEY = "ct.complete_views"


@dataclass
class Salvage:
    """What an unclosed MCAP file still holds: schemas, channels and complete messages in file order."""

    schemas: dict[int, str] = field(default_factory=dict)  # schema id -> message type
    channels: dict[int, tuple[str, int, dict[str, str]]] = field(default_factory=dict)  # id -> topic, schema, metadata
    messages: list[tuple[int, int, memoryview]] = field(default_factory=list)  # (channel id, log time ns, CDR)
    chunks: int = 0  # complete chunks read
    cut_chunk: bool = False  # the last chunk was cut short (its complete records were kept)
    unreadable_bytes: int = 0  # bytes at the end that form no complete top-level record
    closed: bool = False  # the data section ended properly (the file was closed after all)


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > len(buf):
        raise struct.error("string runs past its record")
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _string_map(buf: memoryview, pos: int) -> dict[str, str]:
    (size,) = struct.unpack_from("<I", buf, pos)
    pos, end, out = pos + 4, pos + 4 + size, {}
    while pos < end:
        key, pos = _string(buf, pos)
        out[key], pos = _string(buf, pos)
    return out


def _records(buf: memoryview, salvage: Salvage, top_level: bool) -> int:
    """Parse MCAP records from `buf` into `salvage` until one is incomplete; returns the bytes consumed."""
    pos = 0
    while pos + 9 <= len(buf):
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        body_start, body_end = pos + 9, pos + 9 + length
        if body_end > len(buf):
            if top_level and op == OP_CHUNK:
                _cut_chunk(buf[body_start:], salvage)
            return pos
        body = buf[body_start:body_end]
        if op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", body, 0)
            salvage.schemas[sid], _ = _string(body, 2)
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, p = _string(body, 4)
            _, p = _string(body, p)  # message encoding: cdr
            salvage.channels[cid] = (topic, sid, _string_map(body, p))
        elif op == OP_MESSAGE:
            cid, _, log_time = struct.unpack_from("<HIQ", body, 0)
            salvage.messages.append((cid, log_time, body[22:]))
        elif op == OP_CHUNK and top_level:
            _chunk(body, salvage)
        elif op in (OP_DATA_END, OP_FOOTER) and top_level:
            salvage.closed = True  # the data section ends here: the rest is the summary
            return body_end
        pos = body_end
    return pos


def _chunk_header(body: memoryview) -> tuple[int, int, str, int, int]:
    """uncompressed size, crc, compression, compressed size, offset of the compressed records."""
    _, _, size, crc = struct.unpack_from("<QQQI", body, 0)
    compression, p = _string(body, 28)
    (compressed_size,) = struct.unpack_from("<Q", body, p)
    return size, crc, compression, compressed_size, p + 8


def _chunk(body: memoryview, salvage: Salvage) -> None:
    size, crc, compression, compressed_size, p = _chunk_header(body)
    data = bytes(body[p:p + compressed_size])
    if compression == "zstd":
        data = zstd.decompress(data)
    elif compression:
        raise ScanBagError(f"chunk compression {compression!r}: scan bags use zstd or none")
    if len(data) != size or (crc and crc32(data) != crc):
        raise ScanBagError("a complete chunk fails its size or CRC check: the file is damaged, not just cut short")
    _records(memoryview(data), salvage, top_level=False)
    salvage.chunks += 1


def _cut_chunk(partial: memoryview, salvage: Salvage) -> None:
    """The complete records at the start of a chunk the kill cut short."""
    try:
        _, _, compression, _, p = _chunk_header(partial)
    except struct.error:
        return  # not even its header
    data = bytes(partial[p:])
    if compression == "zstd":
        try:  # a zstd frame decodes incrementally: what arrived decompresses, the rest is missing
            data = zstd.ZstdDecompressor().decompress(data)
        except zstd.ZstdError:
            return
    elif compression:
        return
    salvage.cut_chunk = True
    _records(memoryview(data), salvage, top_level=False)


def salvage_mcap(path: Path) -> Salvage:
    """Every complete schema, channel and message of an MCAP file, however it ends."""
    data = memoryview(path.read_bytes())
    if bytes(data[:8]) != MAGIC:
        raise ScanBagError(f"{path} is not an MCAP file (no MCAP magic at its start)")
    salvage = Salvage()
    try:
        consumed = 8 + _records(data[8:], salvage, top_level=True)
    except (struct.error, UnicodeDecodeError, zstd.ZstdError) as exc:
        raise ScanBagError(f"{path}: a record is malformed ({exc}): the file is damaged, not just cut short") from exc
    salvage.unreadable_bytes = 0 if salvage.closed else len(data) - consumed
    return salvage


def recovered_path(bag: Path) -> Path:
    """Where the recovered copy of a bag folder goes: beside it, `<folder>.recovered`."""
    return bag.with_name(bag.name + RECOVERED_SUFFIX)


def _mcap_file(bag: Path) -> Path:
    if bag.is_file() and bag.suffix == ".mcap":
        bag = bag.parent
    if not bag.is_dir():
        raise ScanBagError(f"no scan bag folder {bag}")
    if (bag / "metadata.yaml").is_file():
        raise ScanBagError(f"{bag} has a metadata.yaml: it was closed, nothing to recover")
    named = bag / f"{bag.name}.mcap"
    if named.is_file():
        return named
    files = sorted(bag.glob("*.mcap"))
    if len(files) != 1:
        raise ScanBagError(f"{bag} holds {len(files)} .mcap files, a scan bag holds one")
    return files[0]


def recover(bag: str | Path, output: str | Path | None = None) -> tuple[Path, str]:
    """Rebuild a killed scan bag into a new folder (default `BAG.recovered`); returns it and a summary."""
    bag = Path(bag).expanduser()
    source = _mcap_file(bag)
    bag = source.parent
    out = Path(output).expanduser() if output is not None else recovered_path(bag)
    if out.exists():
        raise ScanBagError(f"{out} exists already: a recovered bag is never overwritten")
    salvage = salvage_mcap(source)
    store = typestore()
    topics: dict[int, tuple[str, str, list[Qos]]] = {}
    for cid, (topic, sid, meta) in salvage.channels.items():
        msgtype = salvage.schemas.get(sid, "")
        if msgtype not in store.fielddefs:
            raise ScanBagError(f"{source}: topic {topic} has type {msgtype or '(no schema)'!r}, not a scan bag type")
        topics[cid] = (topic, msgtype, parse_qos(meta.get(QOS_KEY, "")))
    messages = sorted((m for m in salvage.messages if m[0] in topics), key=lambda m: m[1])  # stable: file order
    if not messages:
        raise ScanBagError(f"{source} holds no complete message: nothing to recover")
    views = [decode_cdr(store, raw, SCAN_VIEW_TYPE) for cid, _, raw in messages if topics[cid][0] == VIEWS_TOPIC]
    qos = {topic: profiles for topic, _, profiles in topics.values()}
    # Every message is in memory already (views of the file): the queue must hold them all, compressed.
    size = sum(len(raw) for _, _, raw in messages)
    writer = ScanBagWriter(out, queue_bytes=max(DEFAULT_QUEUE_BYTES, size + 1), adaptive=False,
                           offered_qos=lambda topic: qos.get(topic, []))
    writer.open()
    try:
        for cid, log_time, raw in messages:
            topic, msgtype, _ = topics[cid]
            writer.write(topic, msgtype, log_time, raw)
        indices = [int(v.view_index) for v in views]
        pairs = sum(1 for cid, _, _ in messages if topics[cid][0] == COLOR_TOPIC)
        kept = sum(int(v.frames_recorded) for v in views)
        summary = (f"recovered {len(messages)} complete messages of {source.name} (its writer stopped without "
                   f"closing it): {len(views)} complete views {indices}, {kept} of {pairs} frame pairs in them")
        if salvage.unreadable_bytes:
            summary += f"; its last {salvage.unreadable_bytes} bytes hold no complete record"
        if views:
            first = views[0]
            for key, value in (("ct.trial_id", first.trial_id), ("ct.keyframe_name", first.keyframe_name),
                               ("ct.view_count", int(first.view_count)),
                               ("ct.frames_per_view", max(int(v.frames_recorded) for v in views))):
                writer.set_custom_data(key, str(value))
        writer.set_custom_data(COMPLETE_VIEWS_KEY, json.dumps(indices))
        writer.set_custom_data("ct.recovered_from", str(source))
        writer.set_status("interrupted", summary)
        writer.close()
    except BaseException:
        writer.close()
        shutil.rmtree(out, ignore_errors=True)  # our own half-written output, never the original
        raise
    if writer.stats.dropped:
        shutil.rmtree(out, ignore_errors=True)
        raise ScanBagError(f"recovering {bag} dropped {writer.stats.dropped} messages")
    return out, summary


def main(argv: list[str] | None = None) -> int:
    """`ct-bag-recover BAG [--output DIR]`: exit 0 with the new bag's path, 2 with one error line."""
    parser = argparse.ArgumentParser(prog="ct-bag-recover", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("bag", type=Path, help="scan bag folder (or its .mcap file) left by a killed scanner")
    parser.add_argument("--output", "-o", type=Path, default=None,
                        help=f"folder for the recovered bag (default: BAG{RECOVERED_SUFFIX}, beside it; "
                             "never overwritten)")
    args = parser.parse_args(argv)
    done: list = []
    code = run_command("ct-bag-recover", lambda: done.append(recover(args.bag, args.output)))
    if not code:
        print(f"{done[0][0]}: {done[0][1]}")
    return code


if __name__ == "__main__":
    sys.exit(main())
