"""
Rebuild a bag's metadata.yaml from its storage files, and repair MCAP files cut by a crash.

What ``record --reindex DIR`` runs, the counterpart of ``ros2 bag reindex``: it needs nothing
but the storage files, so it also serves bags whose recorder was killed (see
:mod:`cd_control.bags.recorder` for what such a bag holds). Nothing here imports rclpy.
"""

import os
from pathlib import Path
import re
import shutil
import sqlite3
import struct
from typing import Any, Dict

from cd_control.bags.recorder import (BAG_VERSION, EXTENSIONS, NO_MESSAGES, RecorderError,
                                      write_metadata)
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import get_types_from_msg, get_typestore, Stores, TypesysError

__all__ = ['reindex', 'repair_mcap']

_MAGIC = b'\x89MCAP0\r\n'
#: DataEnd record (opcode 0x0F, crc 0) and a footer (0x02) with no summary.
_CLOSING = (b'\x0f' + struct.pack('<QI', 4, 0) + b'\x02' + struct.pack('<QQQI', 20, 0, 0, 0)
            + _MAGIC)


def repair_mcap(path: Path) -> int:
    """
    Make an MCAP file cut off by a crash readable: drop its incomplete tail, add a footer.

    A file that ends with a valid footer is left alone. Otherwise it is truncated after its
    last complete record and closed with a DataEnd record and a footer without summary, which
    readers handle by a linear scan (as ``mcap recover`` does).

    Returns
    -------
    int
        Bytes dropped (0 when the file was complete).

    Raises
    ------
    RecorderError
        When the file does not start with an MCAP header.

    """
    with path.open('r+b') as bio:
        size = bio.seek(0, os.SEEK_END)
        if size >= len(_MAGIC) * 2 + 29:
            bio.seek(-37, os.SEEK_END)
            tail = bio.read()
            if tail[-8:] == _MAGIC and tail[:9] == b'\x02\x14' + bytes(7):
                return 0
        bio.seek(0)
        head = bio.read(len(_MAGIC) + 9)
        if len(head) < 17 or head[:8] != _MAGIC or head[8] != 0x01:
            raise RecorderError(f'{path.name} has no MCAP header; nothing to recover')
        pos = 8
        while pos + 9 <= size:
            bio.seek(pos)
            opcode, length = struct.unpack('<BQ', bio.read(9))
            if pos + 9 + length > size or opcode in (0x0F, 0x02) or (opcode == 0x01 and pos != 8):
                break
            pos += 9 + length
        bio.truncate(pos)
        bio.seek(pos)
        bio.write(_CLOSING)
    return size - pos


def _rollback_sqlite(path: Path) -> None:
    """Roll a killed writer's hot journal back, so that immutable readers see the commits."""
    try:
        conn = sqlite3.connect(path)
        try:
            conn.execute('SELECT count(*) FROM messages').fetchone()
        finally:
            conn.close()
    except sqlite3.Error as err:
        raise RecorderError(f'{path.name}: {err}') from err


def _file_hash(conn: Any) -> str:
    if conn.digest:
        return conn.digest
    if conn.msgdef.format == MessageDefinitionFormat.MSG and conn.msgdef.data:
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        return store.hash_rihs01(conn.msgtype)
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    return jazzy.hash_rihs01(conn.msgtype) if conn.msgtype in jazzy.fielddefs else ''


def _file_info(path: Path, storage: str) -> Dict[str, Any]:
    """Return the metadata of one storage file, read from the file alone."""
    try:
        with Reader(path) as reader:
            count = reader.message_count
            start = reader.start_time if count else NO_MESSAGES
            duration = reader.end_time - 1 - start if count else 0
            topics = [{'topic_metadata': {
                'name': c.topic, 'type': c.msgtype,
                'serialization_format': c.ext.serialization_format,
                'offered_qos_profiles': dump_qos_v9(c.ext.offered_qos_profiles),
                'type_description_hash': _file_hash(c)}, 'message_count': c.msgcount}
                for c in reader.connections]
    except (ReaderError, TypesysError, OSError, sqlite3.Error) as err:
        raise RecorderError(f'{path.name}: cannot read it: {err}') from err
    return {'version': BAG_VERSION, 'storage_identifier': storage,
            'files': [{'path': path.name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': count}],
            'topics_with_message_count': topics, 'custom_data': None, 'ros_distro': 'rosbags'}


def _order(path: Path) -> tuple:
    match = re.search(r'_(\d+)$', path.stem)
    return (int(match.group(1)) if match else -1, path.name)


def reindex(path: Path) -> Dict[str, Any]:
    """
    Rebuild a bag folder's metadata.yaml from its storage files, as ``ros2 bag reindex`` does.

    Files left in staging folders by a killed recorder are repaired (see the module
    docstring) and moved up first; MCAP files without a footer are repaired in place.

    Returns
    -------
    dict
        ``files`` (in order), ``message_count`` and ``recovered`` (files taken from staging).

    Raises
    ------
    RecorderError
        When the folder holds no storage files, mixes storages, or a file cannot be read.

    """
    path = Path(path)
    if not path.is_dir():
        raise RecorderError(f'{path} is not a bag folder')
    recovered = []
    for staging in sorted(p for p in path.iterdir() if p.is_dir()):
        for storage, ext in EXTENSIONS.items():
            inner = staging / f'{staging.name}{ext}'
            if not inner.is_file() or (path / inner.name).exists():
                continue
            if storage == 'mcap':
                try:
                    repair_mcap(inner)
                except RecorderError:
                    continue  # killed before its header reached the disk: nothing in it
            else:
                _rollback_sqlite(inner)
            os.replace(inner, path / inner.name)
            shutil.rmtree(staging)
            recovered.append(inner.name)
    found = {s: sorted(path.glob(f'*{ext}'), key=_order) for s, ext in EXTENSIONS.items()}
    kinds = [s for s, files in found.items() if files]
    if not kinds:
        raise RecorderError(f'{path} holds no .mcap or .db3 storage files')
    if len(kinds) > 1:
        raise RecorderError(f'{path} mixes .mcap and .db3 files; move one kind away')
    storage = kinds[0]
    for file in found[storage]:
        if storage == 'mcap':
            repair_mcap(file)
        else:
            _rollback_sqlite(file)
    infos = [_file_info(f, storage) for f in found[storage]]
    write_metadata(path, infos)
    return {'files': [f.name for f in found[storage]], 'recovered': recovered,
            'message_count': sum(i['files'][0]['message_count'] for i in infos)}
