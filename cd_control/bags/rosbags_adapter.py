"""
The one place that reaches below rosbags' public API: flushing an open storage file.

rosbags 0.11.9's Writer has no flush: its MCAP storage keeps the open chunk in memory and its
sqlite3 storage commits only on close (see :mod:`cd_control.bags.recorder`, 'Durability'). The
recorder's periodic flush therefore uses these storage internals, and nothing else does:

- ``Writer.storage`` (the storage plugin object of an open Writer) and its ``path``;
- MCAP (``McapWriter``): ``chunk.msgs`` (the open chunk's messages), ``close_chunk()``, ``bio``
  (the file object, ``flush()``);
- sqlite3 (``Sqlite3Writer``): ``conn`` (the sqlite3 connection, ``commit()``).

:func:`missing_internals` lists what an installed rosbags lacks of these; the test
``test_recorder_adapter.py`` fails on a rosbags upgrade that changes any of them, and the
functions here raise :class:`AdapterError` (never AttributeError) when one is gone.
"""

from pathlib import Path
from typing import Any, List

from rosbags.rosbag2 import Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

__all__ = ['AdapterError', 'flush_storage', 'missing_internals', 'storage_path']

#: (class, attribute) pairs of an open storage that the recorder uses.
OPEN_MCAP = ('chunk', 'bio')
OPEN_SQLITE3 = ('conn',)


class AdapterError(RuntimeError):
    """rosbags no longer has an internal the recorder relies on (the message names it)."""


def missing_internals(writer: Writer) -> List[str]:
    """Return the internals an *open* Writer lacks (empty when all are there)."""
    storage = getattr(writer, 'storage', None)
    if storage is None:
        return ['Writer.storage']
    missing = [] if hasattr(storage, 'path') else [f'{type(storage).__name__}.path']
    if isinstance(storage, McapWriter):
        missing += [f'McapWriter.{a}' for a in OPEN_MCAP if not hasattr(storage, a)]
        if not callable(getattr(storage, 'close_chunk', None)):
            missing.append('McapWriter.close_chunk()')
        chunk = getattr(storage, 'chunk', None)
        if chunk is not None and not hasattr(chunk, 'msgs'):
            missing.append('McapWriter.chunk.msgs')
    elif isinstance(storage, Sqlite3Writer):
        missing += [f'Sqlite3Writer.{a}' for a in OPEN_SQLITE3 if not hasattr(storage, a)]
    else:
        missing.append(f'a known storage class (got {type(storage).__name__})')
    return missing


def _require(writer: Writer) -> Any:
    missing = missing_internals(writer)
    if missing:
        raise AdapterError('this rosbags lacks what the recorder flushes with: '
                           + ', '.join(missing))
    return writer.storage


def storage_path(writer: Writer) -> Path:
    """Return the path of the open Writer's storage file."""
    return Path(_require(writer).path)


def flush_storage(writer: Writer) -> None:
    """Hand what the open Writer holds to the kernel: MCAP chunk out and flush, sqlite3 commit."""
    storage = _require(writer)
    if isinstance(storage, McapWriter):
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
    else:
        storage.conn.commit()
