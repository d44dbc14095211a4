"""Salvage of damaged ROS 2 bags: the readable part of a truncated or corrupt sqlite3 or mcap storage file.

Byte-level: a sqlite3 file truncated part-way is padded back to its page count and its rows copied in id
order up to the first unreadable one; an mcap file keeps its complete records, closed by a fresh DataEnd and
Footer. :class:`~blur_imu_ros.bagio.InputBag` reads the copy when the bag itself cannot be opened.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
from dataclasses import dataclass
from pathlib import Path


class SalvageError(RuntimeError):
    """Nothing of the bag can be salvaged; the message says why."""


@dataclass(frozen=True)
class Salvage:
    """The readable part of a damaged bag, copied to ``path`` (a bare .db3/.mcap file in a temporary folder)."""

    path: Path
    last_good_ns: int  # recording time of the last readable message (ns)
    reason: str | None  # why the rest is unreadable; None when only the index or metadata was damaged


def salvage(path: Path, folder: Path, error: str) -> Salvage:
    """Copy the readable messages of a truncated or corrupt ROS 2 bag (one sqlite3 or mcap file) to ``folder``.

    The input is only read. Raises SalvageError when nothing can be salvaged (ROS 1 bags, several storage files).
    """
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
        if len(files) != 1:
            raise SalvageError(f"{len(files)} storage files in {path}: cannot salvage")
        path = files[0]
    if path.suffix == ".db3":
        return _salvage_sqlite(path, folder / path.name, error)
    if path.suffix == ".mcap":
        return _salvage_mcap(path, folder / path.name, error)
    raise SalvageError(f"no salvage for {path.name}: only a .db3 or .mcap storage file can be salvaged")


def _salvage_sqlite(src: Path, dst: Path, error: str) -> Salvage:
    """Rows of a damaged rosbag2 sqlite3 file in id order up to the first unreadable one."""
    padded = dst.with_name("padded_" + dst.name)
    shutil.copyfile(src, padded)
    header = padded.read_bytes()[:100]
    if len(header) < 100 or not header.startswith(b"SQLite format 3\0"):
        raise SalvageError("no SQLite header")
    page_size = int.from_bytes(header[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    pages = int.from_bytes(header[28:32], "big")
    if padded.stat().st_size < page_size * pages:  # truncated: restore the size so pages before the cut read
        with padded.open("r+b") as f:
            f.truncate(page_size * pages)
    source = sqlite3.connect(f"file:{padded}?mode=ro", uri=True)
    target = sqlite3.connect(dst)
    try:
        tables = source.execute("SELECT name, sql FROM sqlite_master WHERE type = 'table'").fetchall()
        for name, sql in tables:
            target.execute(sql)
            if name != "messages":
                rows = source.execute(f'SELECT * FROM "{name}"').fetchall()
                if rows:
                    marks = ", ".join("?" * len(rows[0]))
                    target.executemany(f'INSERT INTO "{name}" VALUES ({marks})', rows)
        count, last_ns, reason = 0, 0, None
        try:
            for row in source.execute("SELECT id, topic_id, timestamp, data FROM messages ORDER BY id"):
                target.execute("INSERT INTO messages (id, topic_id, timestamp, data) VALUES (?, ?, ?, ?)", row)
                count, last_ns = count + 1, max(last_ns, int(row[2]))
        except sqlite3.DatabaseError as exc:
            reason = f"sqlite3: {exc} after {count} readable messages"
        for (sql,) in source.execute("SELECT sql FROM sqlite_master WHERE type = 'index' AND sql IS NOT NULL"):
            target.execute(sql)
        target.commit()
    except sqlite3.DatabaseError as exc:
        raise SalvageError(f"sqlite3: {exc}") from exc
    finally:
        source.close()
        target.close()
        padded.unlink()
    return Salvage(dst, last_ns, reason)


_MCAP_MAGIC = b"\x89MCAP0\r\n"
_MCAP_DATA_END, _MCAP_FOOTER, _MCAP_MESSAGE, _MCAP_CHUNK = 0x0F, 0x02, 0x05, 0x06


def _salvage_mcap(src: Path, dst: Path, error: str) -> Salvage:
    """The complete records of a damaged mcap file followed by a fresh DataEnd and Footer (no summary)."""
    data = src.read_bytes()
    if not data.startswith(_MCAP_MAGIC):
        raise SalvageError("no mcap magic at the start")
    pos, end, last_ns, records, complete = len(_MCAP_MAGIC), len(data), 0, 0, False
    while pos + 9 <= end:
        op, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == _MCAP_DATA_END:
            complete = True
            break
        if pos + 9 + length > end:
            break
        body = data[pos + 9 : pos + 9 + length]
        if op == _MCAP_MESSAGE and length >= 22:
            last_ns = max(last_ns, int.from_bytes(body[6:14], "little"))
        elif op == _MCAP_CHUNK and length >= 28:
            last_ns = max(last_ns, int(struct.unpack_from("<QQ", body)[1]))
        pos += 9 + length
        records += 1
    footer = bytes([_MCAP_DATA_END]) + (4).to_bytes(8, "little") + b"\0" * 4
    footer += bytes([_MCAP_FOOTER]) + (20).to_bytes(8, "little") + b"\0" * 20 + _MCAP_MAGIC
    dst.write_bytes(data[:pos] + footer)
    reason = None if complete else f"{error} (the data ends after {records} complete mcap records)"
    return Salvage(dst, last_ns, reason)


__all__ = ["Salvage", "SalvageError", "salvage"]
