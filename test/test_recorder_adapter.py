"""
The rosbags internals the recorder flushes with (issue 14, item 5), checked on live writers.

If a rosbags upgrade renames or removes any of them, these tests fail (naming it) before a
recording silently stops being durable. The flush itself is checked by reading the open file
with the mcap package / sqlite3 directly, not through rosbags.
"""

from pathlib import Path
import sqlite3

from cd_control.bags import rosbags_adapter
from mcap.exceptions import EndOfFile
from mcap.records import Message
from mcap.stream_reader import StreamReader
import pytest
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from std_msgs.msg import String

JAZZY = get_typestore(Stores.ROS2_JAZZY)


def _open(path: Path, plugin: StoragePlugin) -> tuple:
    writer = Writer(path, version=9, storage_plugin=plugin)
    writer.open()
    conn = writer.add_connection('/t', 'std_msgs/msg/String', typestore=JAZZY)
    for i in range(3):
        writer.write(conn, 1000 + i, serialize_message(String(data=f'm{i}')))
    return writer, conn


def _messages_in_open_mcap(path: Path) -> int:
    """Count the messages of an MCAP file still being written (no footer yet), by a scan."""
    count = 0
    with path.open('rb') as stream:
        try:
            for record in StreamReader(stream, emit_chunks=False).records:
                count += isinstance(record, Message)
        except EndOfFile:
            pass
    return count


def test_mcap_internals_and_flush(tmp_path: Path):
    """The MCAP writer still has chunk.msgs, close_chunk(), bio; after a flush the file has 3."""
    writer, _ = _open(tmp_path / 'bag', StoragePlugin.MCAP)
    try:
        assert rosbags_adapter.missing_internals(writer) == []
        rosbags_adapter.flush_storage(writer)
        path = rosbags_adapter.storage_path(writer)
        assert path.suffix == '.mcap' and path.is_file()
        assert _messages_in_open_mcap(path) == 3
    finally:
        writer.close()


def test_sqlite3_internals_and_flush(tmp_path: Path):
    """The sqlite3 writer still has conn; after a flush another connection sees the 3 messages."""
    writer, _ = _open(tmp_path / 'bag', StoragePlugin.SQLITE3)
    try:
        assert rosbags_adapter.missing_internals(writer) == []
        rosbags_adapter.flush_storage(writer)
        path = rosbags_adapter.storage_path(writer)
        with sqlite3.connect(path) as other:
            assert other.execute('SELECT COUNT(*) FROM messages').fetchone()[0] == 3
    finally:
        writer.close()


def test_a_missing_internal_is_named_not_an_attribute_error(tmp_path: Path):
    """A writer whose storage lost ``bio`` (as an upgrade might) gives AdapterError naming it."""
    writer, _ = _open(tmp_path / 'bag', StoragePlugin.MCAP)
    try:
        bio = writer.storage.bio
        del writer.storage.bio
        with pytest.raises(rosbags_adapter.AdapterError, match='McapWriter.bio'):
            rosbags_adapter.flush_storage(writer)
        writer.storage.bio = bio
    finally:
        writer.close()
