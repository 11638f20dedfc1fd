"""MCAP integrity: seal the CRCs rosbags leaves at 0, and validate files with CRC checks.

rosbags 0.11 writes every MCAP CRC as 0 ("not computed"). :func:`seal_crcs` fills in the
chunk, data-section and summary CRCs in place (same bytes, same offsets, per the MCAP
record layout), and :func:`validate_mcap` walks the records, checks every CRC and reads
all messages back with the ``mcap`` library (``validate_crcs=True``). Errors are
:class:`~integer_ros.errors.BagError` naming the file and, where known, the offset.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from pathlib import Path
from typing import Any, BinaryIO

from integer_ros.errors import BagError

_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER, _OP_CHUNK, _OP_DATA_END = 0x02, 0x06, 0x0F
_HEAD = struct.Struct("<BQ")  # record opcode, content length
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary_start, summary_offset_start, crc


def _read_exact(f: BinaryIO, n: int, path: Path, offset: int) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise BagError(f"{path}: truncated at offset {offset + len(data)} "
                       f"(needed {n} bytes from offset {offset})")
    return data


def _chunk_records(body: bytearray, path: Path, offset: int) -> tuple[int, bytes, memoryview]:
    """(stored CRC, compression, records) of a Chunk record body."""
    (stored,) = struct.unpack_from("<I", body, 24)
    (clen,) = struct.unpack_from("<I", body, 28)
    compression = bytes(body[32:32 + clen])
    if 40 + clen > len(body):
        raise BagError(f"{path}: chunk at offset {offset} is corrupt (bad compression field)")
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    records = memoryview(body)[40 + clen:40 + clen + rlen]
    if len(records) != rlen:
        raise BagError(f"{path}: chunk at offset {offset} is corrupt (records overrun it)")
    return stored, compression, records


def _walk_data_section(f: BinaryIO, path: Path, size: int, seal: bool) -> dict[str, Any]:
    """Walk the records up to DataEnd, checking (or with ``seal`` writing) the CRCs.

    Only uncompressed chunks are checked here; the mcap library checks the others.
    """
    f.seek(0)
    magic = f.read(8)
    if magic != _MAGIC:
        raise BagError(f"{path}: not an MCAP file (bad magic at offset 0)")
    crc, pos, chunks, with_crc = zlib.crc32(magic), 8, 0, 0
    while True:
        head = _read_exact(f, 9, path, pos)
        op, length = _HEAD.unpack(head)
        if pos + 9 + length > size:
            raise BagError(f"{path}: truncated or corrupt: record 0x{op:02x} at offset {pos} "
                           f"needs {length} bytes but the file ends at {size}")
        body = bytearray(_read_exact(f, length, path, pos + 9))
        if op == _OP_DATA_END:
            (stored,) = struct.unpack_from("<I", body) if length >= 4 else (0,)
            if seal:
                f.seek(pos + 9)
                f.write(struct.pack("<I", crc))
            elif stored and stored != crc:
                raise BagError(f"{path}: data section CRC mismatch (DataEnd at offset {pos}): "
                               "the file is corrupt")
            return {"chunks": chunks, "chunks_with_crc": with_crc,
                    "data_crc": bool(stored) or seal, "data_end": pos + 9 + length}
        if op == _OP_FOOTER:
            raise BagError(f"{path}: footer at offset {pos} before the DataEnd record: corrupt")
        if op == _OP_CHUNK:
            chunks += 1
            if length < 40:
                raise BagError(f"{path}: chunk at offset {pos} is corrupt ({length} bytes)")
            stored, compression, records = _chunk_records(body, path, pos)
            if not compression:
                actual = zlib.crc32(records)
                if seal and stored != actual:
                    struct.pack_into("<I", body, 24, actual)
                    f.seek(pos + 9 + 24)
                    f.write(body[24:28])
                    f.seek(pos + 9 + length)
                    stored = actual
                elif stored and stored != actual:
                    raise BagError(f"{path}: chunk at offset {pos}: CRC mismatch (stored "
                                   f"0x{stored:08x}, computed 0x{actual:08x}): corrupt data")
            with_crc += bool(stored)
            del records
        crc = zlib.crc32(body, zlib.crc32(head, crc))
        pos += 9 + length


def _check_footer(f: BinaryIO, path: Path, size: int, data_end: int, seal: bool) -> bool:
    """Check (or with ``seal`` write) the summary CRC; returns whether one is present."""
    footer_pos = size - 8 - _FOOTER.size
    if footer_pos < data_end:
        raise BagError(f"{path}: truncated at offset {size}: no footer after the data section")
    f.seek(size - 8)
    if f.read(8) != _MAGIC:
        raise BagError(f"{path}: no closing MCAP magic at offset {size - 8}: truncated?")
    f.seek(footer_pos)
    footer = f.read(_FOOTER.size)
    op, length, summary_start, _offsets, stored = _FOOTER.unpack(footer)
    if op != _OP_FOOTER or length != 20:
        raise BagError(f"{path}: corrupt footer at offset {footer_pos}")
    if summary_start == 0:
        return False
    if not data_end <= summary_start <= footer_pos:
        raise BagError(f"{path}: footer points to a summary at offset {summary_start}, "
                       f"outside {data_end}..{footer_pos}: corrupt")
    f.seek(summary_start)
    crc = zlib.crc32(footer[:25], zlib.crc32(f.read(footer_pos - summary_start)))
    if seal:
        f.seek(footer_pos + 25)
        f.write(struct.pack("<I", crc))
    elif stored and stored != crc:
        raise BagError(f"{path}: summary CRC mismatch (summary at offset {summary_start}): "
                       "corrupt index")
    return bool(stored) or seal


def seal_crcs(path: Path) -> None:
    """Fill in the chunk, data-section and summary CRCs of an MCAP file in place."""
    size = path.stat().st_size
    with path.open("r+b") as f:
        walk = _walk_data_section(f, path, size, seal=True)
        _check_footer(f, path, size, walk["data_end"], seal=True)


# =========================================================================== validation

def mcap_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    files = sorted(path.glob("*.mcap")) if path.is_dir() else []
    if not files:
        raise BagError(f"{path}: no such .mcap file or bag folder with .mcap storage")
    return files


def _count_messages(f: BinaryIO, path: Path) -> tuple[dict[str, str], dict[str, int]]:
    """Topics and message counts via the mcap library, with chunk CRC validation."""
    from mcap.reader import NonSeekingReader, make_reader

    topics: dict[str, str] = {}
    counts: Counter[str] = Counter()
    try:
        f.seek(0)
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None or not summary.chunk_indexes:
            f.seek(0)  # the seeking reader would fall back to reading without CRC checks
            reader = NonSeekingReader(f, validate_crcs=True)
        for schema, channel, _msg in reader.iter_messages(log_time_order=False):
            topics[channel.topic] = schema.name if schema else ""
            counts[channel.topic] += 1
    except Exception as err:  # a corrupt file makes the parser raise almost anything
        raise BagError(f"{path}: cannot read messages ({type(err).__name__}: {err})") from err
    if summary is not None:
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            topics.setdefault(channel.topic, schema.name if schema else "")
            counts.setdefault(channel.topic, 0)
        stats = summary.statistics
        if stats is not None and stats.channel_message_counts:
            expected = Counter()
            for cid, n in stats.channel_message_counts.items():
                expected[summary.channels[cid].topic] += n
            if +expected != +counts:
                raise BagError(f"{path}: index lists {dict(expected)} messages, "
                               f"found {dict(counts)}: corrupt or incomplete")
    return topics, dict(counts)


def _validate_file(path: Path) -> dict[str, Any]:
    size = path.stat().st_size
    with path.open("rb") as f:
        walk = _walk_data_section(f, path, size, seal=False)
        summary_crc = _check_footer(f, path, size, walk["data_end"], seal=False)
        topics, counts = _count_messages(f, path)
    return {"path": str(path), "size": size, "topics": topics, "counts": counts,
            "messages": sum(counts.values()), "chunks": walk["chunks"],
            "chunks_with_crc": walk["chunks_with_crc"], "data_crc": walk["data_crc"],
            "summary_crc": summary_crc}


def validate_mcap(path: str | Path) -> dict[str, Any]:
    """Check an MCAP file (or every .mcap of a bag folder) end to end.

    Walks every record (structure, truncation), checks the chunk, data-section and
    summary CRCs where the writer stored them (MCAP has no per-message CRC), then reads
    every message with ``mcap.reader.make_reader(f, validate_crcs=True)`` and compares
    the counts per topic with the file's index.

    Returns:
        ``path``, ``size``, ``topics`` (topic -> type), ``counts`` (topic -> messages),
        ``messages``, ``chunks``, ``chunks_with_crc``, ``data_crc``, ``summary_crc``.
        For a folder the counts are summed over its files and ``path`` is the folder.

    Raises:
        BagError: naming the file and, where known, the byte offset of the damage.
    """
    files = mcap_files(Path(path))
    reports = [_validate_file(p) for p in files]
    if len(reports) == 1:
        return reports[0]
    merged: dict[str, Any] = {"path": str(path), "files": [r["path"] for r in reports],
                              "topics": {}, "counts": Counter()}
    for r in reports:
        merged["topics"].update(r["topics"])
        merged["counts"].update(r["counts"])
    merged["counts"] = dict(merged["counts"])
    for key in ("size", "messages", "chunks", "chunks_with_crc"):
        merged[key] = sum(r[key] for r in reports)
    for key in ("data_crc", "summary_crc"):
        merged[key] = all(r[key] for r in reports)
    return merged

