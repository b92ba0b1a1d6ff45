"""
The bag-writing core of the ``record`` executable: rosbag2 bags through rosbags' Writer, no rclpy.

A bag is a folder ``DIR`` in the rosbag2 multi-file layout that ``ros2 bag info/play`` and
rosbags' ``AnyReader`` read: ``DIR/metadata.yaml`` plus the storage files ``DIR/DIR_0.mcap``,
``DIR/DIR_1.mcap``, ... (``.db3`` with sqlite3), one per split. Each file is written by its own
``rosbags.rosbag2.Writer`` (format version 9) in a staging folder ``DIR/DIR_k/``; when the file
is closed (complete, with its MCAP summary or sqlite3 commit) it is moved up to ``DIR/`` and
``DIR/metadata.yaml`` is rewritten atomically to list every closed file, merging the per-file
metadata the Writer wrote (topic types, RIHS01 type description hashes, offered QoS profiles).

Durability. rosbags 0.11.9's writers buffer (read in its source): the MCAP writer keeps the
open chunk in memory until it passes 1 MiB and writes the summary and footer only on close;
the sqlite3 writer commits only on close; and ``metadata.yaml`` is written only on close. A
killed process would lose the whole open file. So every ``flush_interval_s`` (default 1 s) the
caller's :meth:`BagRecorder.tick` closes the pending MCAP chunk and flushes the file, or
commits the sqlite3 transaction. After a SIGKILL:

- the closed files are listed in ``metadata.yaml`` and read as they are;
- the open file is in its staging folder, readable up to its last flush once
  ``record --reindex DIR`` (:func:`cd_control.bags.reindex.reindex`) has repaired it (MCAP:
  truncated after the last complete record and closed with a DataEnd record and a footer
  without summary, which rosbags and the mcap library read by a linear scan; sqlite3: the hot
  journal rolled back), moved it up and rebuilt ``metadata.yaml`` from the storage files.

So a kill loses the messages written in the last ``flush_interval_s`` plus one tick of the
caller (the ``record`` node ticks every 0.1 s): measured with 90 Hz of 650-lane profiles and
SIGKILL at random times, at most 0.99 s of messages lost with 1 s (5 kills each for MCAP and
sqlite3) and 0.30 s with 0.2 s. Without the reindex step a kill loses the whole open file (all
of it when the bag was never split; bound it with ``max_bag_duration_s``). Flushing hands the
data to the kernel, which a killed process cannot lose; only closed files and
``metadata.yaml`` are fsynced, so a power cut can lose more.

Splits: a new file starts once the open one holds ``max_bag_size`` bytes (on disk plus its
unflushed payload), or ``max_bag_duration_s`` passed, like ``ros2 bag record -b/-d``. Message
timestamps are the receive times given to :meth:`BagRecorder.write`, made non-decreasing.
"""

from dataclasses import dataclass
import os
from pathlib import Path
import shutil
import sqlite3
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

from cd_control.bags.rosbags_adapter import AdapterError, flush_storage, storage_path
from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import get_typestore, Stores, TypesysError
from rosbags.typesys.store import Typestore
import yaml

__all__ = ['BAG_VERSION', 'BagRecorder', 'EXTENSIONS', 'NO_MESSAGES', 'RecorderConfig',
           'RecorderError', 'STORAGES', 'TopicCounts', 'fsync_path', 'write_metadata']

STORAGES = ('mcap', 'sqlite3')
EXTENSIONS = {'mcap': '.mcap', 'sqlite3': '.db3'}
_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
#: rosbag2 metadata format version written (Jazzy writes 9).
BAG_VERSION = 9
#: The starting time rosbags writes for a file without messages.
NO_MESSAGES = 2 ** 63 - 1


class RecorderError(Exception):
    """A bag that cannot be written or reindexed, with the reason."""


@dataclass(frozen=True)
class RecorderConfig:
    """
    Where and how a bag is written.

    Attributes
    ----------
    path : pathlib.Path
        The bag folder; it must not exist yet.
    storage : str
        ``mcap`` (default, as Jazzy) or ``sqlite3``.
    max_bag_size : int
        Split once a file holds this many bytes (0: never).
    max_bag_duration_s : float
        Split after this many seconds of the recorder's clock (0: never).
    flush_interval_s : float
        Flush the open file this often (0: only at splits and close).

    """

    path: Path
    storage: str = 'mcap'
    max_bag_size: int = 0
    max_bag_duration_s: float = 0.0
    flush_interval_s: float = 1.0

    def __post_init__(self) -> None:
        """Check the values."""
        object.__setattr__(self, 'path', Path(self.path))
        if self.storage not in STORAGES:
            raise RecorderError(f"storage must be one of {', '.join(STORAGES)}, "
                                f'got {self.storage!r}')
        for name in ('max_bag_size', 'max_bag_duration_s', 'flush_interval_s'):
            value = getattr(self, name)
            if not value >= 0 or value == float('inf'):
                raise RecorderError(f'{name} must be finite and >= 0, got {value}')


@dataclass
class TopicCounts:
    """Messages of one topic: received, written to storage, and written and flushed."""

    msgtype: str
    received: int = 0
    written: int = 0
    flushed: int = 0


@dataclass
class _Topic:
    msgtype: str
    qos: List[Qos]
    msgdef: Optional[str]
    rihs01: Optional[str]


def fsync_path(path: Path) -> None:
    """Flush a file or folder to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_metadata(path: Path, infos: Sequence[Dict[str, Any]]) -> None:
    """
    Merge per-file metadata into ``path/metadata.yaml``, atomically (tmp file, fsync, rename).

    Parameters
    ----------
    path : pathlib.Path
        The bag folder.
    infos : sequence of dict
        One ``rosbag2_bagfile_information`` dict per storage file, in order, as rosbags'
        Writer writes it; topics are merged by name and their counts summed.

    """
    topics: Dict[str, Dict[str, Any]] = {}
    for info in infos:
        for entry in info['topics_with_message_count']:
            name = entry['topic_metadata']['name']
            if name in topics:
                topics[name]['message_count'] += entry['message_count']
            else:
                topics[name] = {'topic_metadata': dict(entry['topic_metadata']),
                                'message_count': entry['message_count']}
    files = [f for info in infos for f in info['files']]
    used = [f for f in files if f['message_count']]
    start = min((f['starting_time']['nanoseconds_since_epoch'] for f in used),
                default=NO_MESSAGES)
    end = max((f['starting_time']['nanoseconds_since_epoch'] + f['duration']['nanoseconds']
               for f in used), default=start)
    merged = {'rosbag2_bagfile_information': {
        'version': infos[0]['version'], 'storage_identifier': infos[0]['storage_identifier'],
        'relative_file_paths': [f['path'] for f in files],
        'duration': {'nanoseconds': end - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f['message_count'] for f in files),
        'topics_with_message_count': list(topics.values()),
        'compression_format': '', 'compression_mode': '', 'files': files,
        'custom_data': infos[0].get('custom_data'),
        'ros_distro': infos[0].get('ros_distro', 'rosbags')}}
    tmp = path / 'metadata.yaml.tmp'
    with tmp.open('w', encoding='utf8') as stream:
        yaml.safe_dump(merged, stream, default_flow_style=False, sort_keys=False)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, path / 'metadata.yaml')
    fsync_path(path)


class BagRecorder:
    """
    Write serialized messages into a rosbag2 bag, split, flush and count them.

    Parameters
    ----------
    config : RecorderConfig
        Output folder, storage and split/flush settings.
    typestore : rosbags Typestore, optional
        Where message definitions and hashes come from; ROS 2 Jazzy's by default.
    clock : callable
        Monotonic seconds, for the flush and split intervals (for tests).

    """

    def __init__(self, config: RecorderConfig, typestore: Optional[Typestore] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self._typestore = typestore or get_typestore(Stores.ROS2_JAZZY)
        self._clock = clock
        self._topics: Dict[str, _Topic] = {}
        self._counts: Dict[str, TopicCounts] = {}
        self._connections: Dict[str, Any] = {}
        self._infos: List[Dict[str, Any]] = []
        self._writer: Optional[Writer] = None
        self._segment = ''
        self._segment_messages = 0
        self._segment_opened = 0.0
        self._unflushed_bytes = 0
        self._last_flush = 0.0
        self._last_ts = 0
        self.last_error = ''

    @property
    def files(self) -> List[str]:
        """Return the closed storage files, relative to the bag folder."""
        return [f['path'] for info in self._infos for f in info['files']]

    def __enter__(self) -> 'BagRecorder':
        """Open the bag."""
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        """Close the bag."""
        self.close()

    def start(self) -> None:
        """Create the bag folder and its first file."""
        path = self.config.path
        if path.exists():
            raise RecorderError(f'{path} exists already; give a new bag folder')
        try:
            path.mkdir(parents=True)
        except OSError as err:
            raise RecorderError(f'cannot create {path}: {err.strerror}') from err
        self._open_segment()

    def _open_segment(self) -> None:
        self._segment = f'{self.config.path.name}_{len(self._infos)}'
        try:
            writer = Writer(self.config.path / self._segment, version=BAG_VERSION,
                            storage_plugin=_PLUGINS[self.config.storage])
            writer.open()
        except (OSError, WriterError) as err:
            raise RecorderError(f'cannot open {self._segment}: {err}') from err
        self._writer = writer
        self._connections = {name: self._add(name, topic) for name, topic in self._topics.items()}
        self._segment_messages = 0
        self._segment_opened = self._clock()
        self.flush()

    def _add(self, name: str, topic: _Topic) -> Any:
        assert self._writer is not None
        return self._writer.add_connection(name, topic.msgtype, typestore=self._typestore,
                                           msgdef=topic.msgdef, rihs01=topic.rihs01,
                                           serialization_format='cdr',
                                           offered_qos_profiles=topic.qos)

    def add_topic(self, name: str, msgtype: str, offered_qos: Sequence[Qos] = (),
                  msgdef: Optional[str] = None, rihs01: Optional[str] = None) -> None:
        """
        Register a topic; its QoS and type stay the same for the whole bag.

        Parameters
        ----------
        name : str
            Fully qualified topic name, e.g. ``/pm1/profile``.
        msgtype : str
            ROS 2 type name, e.g. ``std_msgs/msg/Float64MultiArray``.
        offered_qos : sequence of rosbags Qos
            The publishers' offered QoS profiles, recorded in the metadata.
        msgdef, rihs01 : str, optional
            Definition (ros2msg) and RIHS01 hash of a type the typestore does not know.

        Raises
        ------
        RecorderError
            When the topic is known already, or its type is neither in the typestore nor given.

        """
        if self._writer is None:
            raise RecorderError('the bag is not open')
        if name in self._topics:
            raise RecorderError(f'topic {name} is recorded already')
        if (msgdef is None or rihs01 is None) and msgtype not in self._typestore.fielddefs:
            raise RecorderError(f'{name}: message type {msgtype} is unknown to the typestore')
        topic = _Topic(msgtype, list(offered_qos), msgdef, rihs01)
        try:
            self._connections[name] = self._add(name, topic)
        except (TypesysError, WriterError, KeyError) as err:
            raise RecorderError(f'{name}: cannot record type {msgtype}: {err}') from err
        self._topics[name] = topic
        self._counts[name] = TopicCounts(msgtype)

    def write(self, name: str, timestamp_ns: int, data: bytes) -> bool:
        """
        Write one serialized (CDR) message of a registered topic.

        Returns
        -------
        bool
            False when the storage refused it (counted as received, not written; the reason
            is in :attr:`last_error`).

        """
        counts = self._counts[name]
        counts.received += 1
        if self._writer is None:
            self.last_error = 'the bag is closed'
            return False
        try:
            if (self.config.max_bag_size and self._segment_messages
                    and self._segment_size() >= self.config.max_bag_size):
                self.split()
            self._last_ts = max(int(timestamp_ns), self._last_ts)
            self._writer.write(self._connections[name], self._last_ts, data)
        except (OSError, WriterError, RecorderError, sqlite3.Error) as err:
            self.last_error = f'{name}: {err}'
            return False
        counts.written += 1
        self._segment_messages += 1
        self._unflushed_bytes += len(data)
        return True

    def _segment_size(self) -> int:
        assert self._writer is not None
        return storage_path(self._writer).stat().st_size + self._unflushed_bytes

    def flush(self) -> None:
        """Hand everything written so far to the kernel (MCAP chunk out, sqlite3 commit)."""
        if self._writer is not None:
            try:
                flush_storage(self._writer)  # the only use of rosbags internals
            except AdapterError as err:
                raise RecorderError(str(err)) from err
        self._mark_flushed()

    def _mark_flushed(self) -> None:
        self._unflushed_bytes = 0
        self._last_flush = self._clock()
        for counts in self._counts.values():
            counts.flushed = counts.written

    def tick(self) -> None:
        """Split or flush when their interval has passed; call it often (e.g. every 0.1 s)."""
        if self._writer is None:
            return
        now = self._clock()
        try:
            if (self.config.max_bag_duration_s and self._segment_messages
                    and now - self._segment_opened >= self.config.max_bag_duration_s):
                self.split()
            elif (self.config.flush_interval_s
                  and now - self._last_flush >= self.config.flush_interval_s):
                self.flush()
        except (OSError, WriterError, sqlite3.Error, RecorderError) as err:
            self.last_error = f'flush: {err}'

    def split(self) -> None:
        """Close the open file (listing it in metadata.yaml) and start the next one."""
        self._close_segment()
        self._open_segment()

    def _close_segment(self) -> None:
        writer, self._writer = self._writer, None
        assert writer is not None and writer.storage is not None
        staging = writer.path
        if not self._segment_messages and self._infos:
            writer.abort()  # an empty trailing file adds nothing
            shutil.rmtree(staging)
            return
        try:
            name = storage_path(writer).name
            writer.close()
            fsync_path(staging / name)
            os.replace(staging / name, self.config.path / name)
            info = yaml.safe_load((staging / 'metadata.yaml').read_text('utf8'))
            shutil.rmtree(staging)
        except (OSError, WriterError, sqlite3.Error) as err:
            raise RecorderError(f'cannot close {staging.name}: {err}') from err
        self._infos.append(info['rosbag2_bagfile_information'])
        write_metadata(self.config.path, self._infos)
        self._mark_flushed()

    def close(self) -> None:
        """Close the open file and write the final metadata.yaml (idempotent)."""
        if self._writer is not None:
            self._close_segment()

    def counts(self) -> Dict[str, TopicCounts]:
        """Return the message counts per topic (a copy)."""
        return {k: TopicCounts(**vars(v)) for k, v in self._counts.items()}

    def status(self) -> Dict[str, Any]:
        """Return the counts and files as a JSON-ready dict, for ``~/status``."""
        counts = self._counts.values()
        return {'bag': str(self.config.path), 'storage': self.config.storage,
                'files': self.files, 'open_file': self._segment if self._writer else '',
                'topics': {k: vars(v) for k, v in sorted(self._counts.items())},
                'received': sum(c.received for c in counts),
                'written': sum(c.written for c in counts),
                'lost': sum(c.received - c.written for c in counts),
                'last_error': self.last_error}
