"""rosbag2 I/O shared by `record` and `analyze` (no rclpy import here).

- Type store: rosbags' ROS 2 Jazzy store plus the project's own interfaces, registered from their
  .msg files found through the ament index (share/fish_msgs/msg/*.msg), falling back to the
  source tree (ros_ws/src/fish_msgs/msg). Never hand-copied definitions.
- BagWriter: a thread-safe rosbags Writer wrapper with periodic flushing, so a bag cut by SIGKILL is
  readable up to its last flushed chunk (MCAP: the pending chunk is closed and written out every
  flush period; sqlite3: the open transaction is committed every flush period).
- BagStream: a bag's messages in stamp order, streamed from a complete bag (tools/play), salvaged
  into memory from a cut one.
- read_bag: reads a complete bag with rosbags' Reader, and a bag without metadata.yaml or with a cut
  storage file by scanning the storage file itself (MCAP records in order / sqlite tables), reporting
  it as truncated ("bag truncated: read N messages up to t=...").
"""

from __future__ import annotations

import json
import mmap
import os
import sqlite3
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from fish_core import topics
from fish_core.interfaces import (  # noqa: F401 - the type store and QoS helpers, re-exported for the tools
    ensure_type,
    interface_dir,
    msgdef_and_hash,
    project_typestore,
    types_from_package,
    typestore_for_connections,
)
from fish_core.qos import adapt_qos, qos_dicts, rosbags_qos  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]
RUN_INFO_TOPIC = topics.resolve(topics.RUN_INFO)     # /fishrig/run_info (under a namespace: /NS/...)
RUN_INFO_KEY = 'fishrig.run_info'
MCAP_MAGIC = b'\x89MCAP0\r\n'


class BagError(Exception):
    """A bag (or a path given as one) cannot be read; the message is meant for the user."""


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------

class BagWriter:
    """rosbags Writer + lock + counts + periodic flush (MCAP chunk close / sqlite commit).

    What a hard kill loses: the messages since the last flush (at most `flush_period` seconds' worth,
    or the 1 MiB chunk rosbags closes by itself), the MCAP summary/index and metadata.yaml (read_bag
    rebuilds what it needs by scanning). Writing relies on rosbags 0.11's storage plugins
    (McapWriter.close_chunk/bio, Sqlite3Writer.conn), pinned in requirements/constraints.txt.
    """

    def __init__(self, path, storage: str = 'mcap', flush_period: float = 1.0, store=None,
                 compression='none'):
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already, not overwriting')
        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise BagError(f'unknown storage {storage!r} (mcap or sqlite3)')
        self.storage = storage
        self.store = store or project_typestore()
        self.flush_period = float(flush_period)
        self.lock = threading.Lock()
        if compression not in ('none', 'zstd') or (compression == 'zstd' and storage != 'mcap'):
            raise BagError(f'compression {compression!r}: only none, or zstd with mcap (chunk compression)')
        self.writer = Writer(self.path, version=9, storage_plugin=plugins[storage])
        if compression == 'zstd':
            # MCAP chunks compressed with zstd (rosbag2's storage-level compression, as its zstd presets);
            # each flush still closes a whole chunk, so a hard kill keeps every flushed one readable
            from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
            self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.writer.open()
        self.connections = {}           # topic -> rosbags Connection
        self.counts = {}                # topic -> messages written
        self.types = {}                 # topic -> msgtype
        self._last_flush = time.monotonic()
        self.closed = False

    def add_topic(self, topic, msgtype, offers=(), rihs01=None):
        """Register a topic (its type must be known to the store); returns the connection."""
        with self.lock:
            if topic in self.connections:
                return self.connections[topic]
            if not ensure_type(self.store, msgtype):
                raise BagError(f'no message definition for {msgtype} (topic {topic})')
            msgdef, digest = msgdef_and_hash(self.store, msgtype)
            conn = self.writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01 or digest,
                                              offered_qos_profiles=[rosbags_qos(o) for o in offers])
            self.connections[topic] = conn
            self.counts[topic] = 0
            self.types[topic] = msgtype
            return conn

    def write(self, topic, timestamp_ns, data):
        with self.lock:
            self._write(topic, timestamp_ns, data)
            self._flush_if_due()

    def write_many(self, items):
        """items: iterable of (topic, timestamp_ns, data); one lock acquisition."""
        with self.lock:
            for topic, stamp, data in items:
                self._write(topic, stamp, data)
            self._flush_if_due()

    def _write(self, topic, stamp, data):
        self.writer.write(self.connections[topic], int(stamp), data)
        self.counts[topic] += 1

    def flush_if_due(self):
        with self.lock:
            self._flush_if_due()

    def _flush_if_due(self):
        if (self.flush_period > 0 and not self.closed
                and time.monotonic() - self._last_flush >= self.flush_period):
            self._flush()

    def write_message(self, topic, timestamp_ns, msg, msgtype):
        self.write(topic, timestamp_ns, self.store.serialize_cdr(msg, msgtype))

    def set_custom_data(self, key, value: str):
        with self.lock:
            self.writer.set_custom_data(key, value)

    def flush(self):
        with self.lock:
            self._flush()

    def write_through(self):
        """What is written so far handed to the kernel (MCAP: the open chunk closed and written;
        sqlite3: committed), without the fsync of a periodic flush: a SIGKILL of this process then
        loses none of it (a power cut still may). Strict lockstep's recorder calls it before it
        answers a step, so an answered step is never one a kill can take with it."""
        with self.lock:
            self._write_through()

    def _write_through(self):
        storage = self.writer.storage
        if storage is None:
            return None
        if self.storage == 'mcap':
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
        else:
            storage.conn.commit()
        return storage

    def _flush(self):
        self._last_flush = time.monotonic()
        storage = self._write_through()
        if storage is not None and self.storage == 'mcap':
            os.fsync(storage.bio.fileno())

    def close(self):
        with self.lock:
            if not self.closed:
                self.closed = True
                self.writer.close()
        return dict(self.counts)


def write_synthetic_bag(path, messages, storage='mcap', custom_data=None, offers=None):
    """Write a bag from (topic, msgtype, timestamp_ns, message_object) tuples (tests, benches)."""
    writer = BagWriter(path, storage=storage, flush_period=-1)
    try:
        for key, value in (custom_data or {}).items():
            writer.set_custom_data(key, value)
        for topic, msgtype, stamp, msg in messages:
            if topic not in writer.connections:
                writer.add_topic(topic, msgtype, offers=(offers or {}).get(topic, ()))
            writer.write_message(topic, stamp, msg, msgtype)
    finally:
        writer.close()
    return Path(path)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------

@dataclass
class ConnInfo:
    topic: str
    msgtype: str
    msgdef: str = ''
    msgdef_format: object = 'ros2msg'
    digest: str = ''
    count: int = 0
    offered_qos: str | list = ''


@dataclass
class BagContents:
    """What read_bag found: connections, raw messages of the requested topics, and how complete it is."""
    path: Path
    storage: str
    connections: list = field(default_factory=list)
    messages: dict = field(default_factory=dict)      # topic -> list of (timestamp_ns, raw bytes)
    message_count: int = 0                             # all topics
    start_ns: int | None = None
    end_ns: int | None = None
    truncated: bool = False
    note: str = ''                                     # "bag truncated: ..." or ''
    custom_data: dict = field(default_factory=dict)
    _store: object = None

    def topics(self):
        return {c.topic: c.msgtype for c in self.connections}

    def topic_of_type(self, msgtype):
        return [c.topic for c in self.connections if c.msgtype == msgtype]

    @property
    def store(self):
        if self._store is None:
            self._store = typestore_for_connections(self.connections)
        return self._store

    def deserialize(self, topic):
        """[(timestamp_ns, message)] of one topic (an undecodable message ends the list, noted)."""
        msgtype = self.topics()[topic]
        out = []
        for stamp, raw in self.messages.get(topic, []):
            try:
                out.append((stamp, self.store.deserialize_cdr(raw, msgtype)))
            except Exception:   # a cut message at the very end of a salvaged bag
                self.note = (self.note + '; ' if self.note else '') + f'undecodable message on {topic}'
                break
        return out

    def run_info(self):
        """The recorder's run context: last fishrig/run_info message (any namespace), else custom
        metadata, else {}."""
        for topic in self.messages:
            if topics.split_namespace(topic, topics.RUN_INFO) is None or not self.messages[topic]:
                continue
            try:
                return json.loads(self.deserialize(topic)[-1][1].data)
            except (ValueError, IndexError, AttributeError):
                pass
        try:
            return json.loads(self.custom_data.get(RUN_INFO_KEY, '{}'))
        except ValueError:
            return {}


def is_bag_dir(path) -> bool:
    path = Path(path)
    return path.is_dir() and ((path / 'metadata.yaml').is_file() or any(path.glob('*.mcap'))
                              or any(path.glob('*.db3')))


PART_PREFIX = '.part-'     # a recorder's file being written into an existing bag (tools/record --append)


def storage_files(folder) -> list[Path]:
    """The storage files of a bag folder: its own, then those of parts still being (or cut while
    being) written, in order."""
    folder = Path(folder)
    own = sorted(folder.glob('*.mcap')) + sorted(folder.glob('*.db3'))
    parts = sorted((p for p in folder.glob(PART_PREFIX + '*') if p.is_dir()), key=lambda p: p.name)
    return own + [f for part in parts for f in sorted(part.glob('*.mcap')) + sorted(part.glob('*.db3'))]


def listed_files(folder) -> list[str]:
    """relative_file_paths of the folder's metadata.yaml ([] without one)."""
    import yaml
    try:
        meta = yaml.safe_load((Path(folder) / 'metadata.yaml').read_text())
        return list(meta['rosbag2_bagfile_information']['relative_file_paths'])
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return []


def read_bag(path, topics=None) -> BagContents:
    """Read a bag folder (or a lone .mcap/.db3 file). topics: keep raw messages of these only (None: all).

    A folder's files listed in its metadata.yaml are read with rosbags; any other storage file in it
    (a file cut by a kill before metadata.yaml was written, a part a restarted recorder was writing)
    is scanned record by record and merged in, and the result is marked truncated."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_file():
        if path.suffix not in ('.mcap', '.db3'):
            raise BagError(f'{path}: not a rosbag2 bag (expected a bag folder, .mcap or .db3)')
        files, folder = [path], path.parent
    else:
        folder = path
        files = storage_files(path)
        if not files and not (path / 'metadata.yaml').is_file():
            raise BagError(f'{path}: not a rosbag2 bag (no metadata.yaml, .mcap or .db3 inside)')
    wanted = None if topics is None else set(topics)
    result, reason = None, ''
    if path.is_dir() and (path / 'metadata.yaml').is_file():
        listed = {(path / f).resolve() for f in listed_files(path)}
        try:
            result = _read_complete(path, wanted)
            files = [f for f in files if f.resolve() not in listed]
            if not files:
                return result
            reason = f'{len(files)} storage file(s) not closed (recording cut, or a part being written)'
        except BagError:
            raise
        except Exception as err:   # cut or damaged storage: fall back to scanning
            reason = f'rosbags could not read it ({type(err).__name__}: {err})'
            result = None
    else:
        reason = 'metadata.yaml missing (recording was not closed)'
    if not files and result is None:
        raise BagError(f'{path}: bag has metadata.yaml but no storage file')
    for file in files:
        part = _scan_mcap(file, wanted) if file.suffix == '.mcap' else _scan_sqlite(file, wanted)
        result = part if result is None else _merge(result, part)
    result.path = folder
    result.truncated = True
    when = ('no messages' if result.start_ns is None else
            f'up to t={(result.end_ns - result.start_ns) * 1e-9:.3f} s after the first message '
            f'(stamp {result.end_ns * 1e-9:.3f})')
    result.note = f'bag truncated: read {result.message_count} messages {when}; {reason}'
    return result


def repair_bag(path, log=print) -> dict:
    """Make a bag folder whole after a kill: every storage file that is not closed (cut MCAP, part
    folders) is rewritten, from what can be read of it, as a complete file of the bag, and one
    metadata.yaml lists them all, so rosbags, ros2 bag and every MCAP reader open it. Nothing
    readable is dropped; the cut originals are kept as <file>.cut until the rewrite is complete.
    Returns {'files': [...], 'repaired': n, 'messages': n}."""
    path = Path(path)
    listed = {(path / f).resolve() for f in listed_files(path)}
    todo = [f for f in storage_files(path) if f.resolve() not in listed]
    if not todo and (path / 'metadata.yaml').is_file():
        return {'files': listed_files(path), 'repaired': 0, 'messages': None}
    n = 0
    import shutil
    for file in todo:
        if file.parent != path and (file.parent / 'metadata.yaml').is_file():
            name = _next_file_name(path, file.suffix)      # a part closed normally: it just joins the bag
            file.rename(path / name)
            _merge_metadata(path, file.parent / 'metadata.yaml', name)
            shutil.rmtree(file.parent)
            continue
        if file.suffix == '.mcap' and file.stat().st_size < len(MCAP_MAGIC):
            # its recorder was killed before it wrote the header: nothing was recorded in it
            file.unlink()
            if file.parent != path:
                shutil.rmtree(file.parent, ignore_errors=True)
            log(f'removed {file}: empty (its recorder was killed before it wrote anything)')
            continue
        contents = _scan_mcap(file, None) if file.suffix == '.mcap' else _scan_sqlite(file, None)
        tmp = path / f'.repair-{file.stem}'
        if tmp.exists():
            shutil.rmtree(tmp)
        store = typestore_for_connections(contents.connections)
        w = BagWriter(tmp, storage='mcap' if file.suffix == '.mcap' else 'sqlite3', flush_period=0.0,
                      store=store)
        msgs = []
        for conn in contents.connections:
            w.add_topic(conn.topic, conn.msgtype, offers=qos_dicts(conn.offered_qos),
                        rihs01=conn.digest or None)
            msgs += [(stamp, conn.topic, raw) for stamp, raw in contents.messages.get(conn.topic, [])]
        msgs.sort(key=lambda m: m[0])
        w.write_many([(topic, stamp, raw) for stamp, topic, raw in msgs])
        for key, value in contents.custom_data.items():
            w.set_custom_data(key, value)
        w.close()
        name = _next_file_name(path, file.suffix)
        new = next(tmp.glob('*' + file.suffix))
        file.rename(file.with_name(file.name + '.cut'))
        new.rename(path / name)
        _merge_metadata(path, tmp / 'metadata.yaml', name)
        shutil.rmtree(tmp)
        if file.parent != path:
            shutil.rmtree(file.parent, ignore_errors=True)
        n += 1
        log(f'repaired {file} -> {path / name} ({len(msgs)} messages)')
    for cut in path.rglob('*.cut'):
        cut.unlink()
    return {'files': listed_files(path), 'repaired': n, 'messages': None}


def newest_file_messages(folder, topic):
    """[(timestamp_ns, raw), ...] of ``topic`` in the newest file of a complete bag folder (after
    repair_bag) that holds any, [] if none does: its files are read newest first, one at a time, so
    only the last files are scanned (a restarted recorder asks this of the file its predecessor
    wrote; bag time is receipt time, so it picks the newest by the messages' own stamps)."""
    folder = Path(folder)
    for name in reversed(listed_files(folder)):
        file = folder / name
        if not file.is_file():
            continue
        part = _scan_mcap(file, {topic}) if file.suffix == '.mcap' else _scan_sqlite(file, {topic})
        msgs = part.messages.get(topic)
        if msgs:
            return list(msgs)
    return []


def _next_file_name(folder, suffix):
    k = 0
    while (Path(folder) / f'{Path(folder).name}_{k}{suffix}').exists():
        k += 1
    return f'{Path(folder).name}_{k}{suffix}'


def _merge_metadata(folder, part_metadata, file_name):
    """Add a closed part (its own metadata.yaml) to the bag's metadata.yaml as one more file (the way
    ros2 bag lists the files of a split bag): counts and times summed, topics merged."""
    import yaml
    part = yaml.safe_load(Path(part_metadata).read_text())['rosbag2_bagfile_information']
    for f in part.get('files', []):
        f['path'] = file_name
    part['relative_file_paths'] = [file_name]
    target = Path(folder) / 'metadata.yaml'
    if not target.is_file():
        info = part
    else:
        info = yaml.safe_load(target.read_text())['rosbag2_bagfile_information']
        start = min(info['starting_time']['nanoseconds_since_epoch'],
                    part['starting_time']['nanoseconds_since_epoch'])
        end = max(info['starting_time']['nanoseconds_since_epoch'] + info['duration']['nanoseconds'],
                  part['starting_time']['nanoseconds_since_epoch'] + part['duration']['nanoseconds'])
        info['starting_time']['nanoseconds_since_epoch'] = start
        info['duration']['nanoseconds'] = end - start
        info['message_count'] += part['message_count']
        topics_ = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
        for t in part['topics_with_message_count']:
            name = t['topic_metadata']['name']
            if name in topics_:
                topics_[name]['message_count'] += t['message_count']
            else:
                info['topics_with_message_count'].append(t)
        info['relative_file_paths'] = list(info['relative_file_paths']) + [file_name]
        info['files'] = list(info.get('files', [])) + list(part.get('files', []))
        info['custom_data'] = {**(info.get('custom_data') or {}), **(part.get('custom_data') or {})}
    from fish_core.atomic import atomic_write
    text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
    atomic_write(target, lambda fh: fh.write(text), binary=False)


def _read_complete(path, wanted):
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:
        raise RuntimeError(str(err)) from err
    try:
        conns = [ConnInfo(c.topic, c.msgtype, c.msgdef.data, c.msgdef.format, c.digest, c.msgcount,
                          getattr(c.ext, 'offered_qos_profiles', '')) for c in reader.connections]
        meta = getattr(getattr(reader, 'storage', None), 'metadata', None)
        out = BagContents(path=path, storage=_storage_name(path), connections=conns,
                          custom_data=dict(getattr(meta, 'custom', None) or {}))
        out.message_count = reader.message_count
        if reader.message_count:
            out.start_ns, out.end_ns = reader.start_time, reader.end_time - 1
        select = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn in reader.connections:
            if wanted is None or conn.topic in wanted:
                out.messages.setdefault(conn.topic, [])
        if select:
            for conn, stamp, raw in reader.messages(connections=select):
                out.messages[conn.topic].append((stamp, bytes(raw)))
        return out
    finally:
        reader.close()


def _storage_name(path):
    return 'mcap' if any(Path(path).glob('*.mcap')) else 'sqlite3'


def _merge(a, b):
    a.connections += [c for c in b.connections if c.topic not in {x.topic for x in a.connections}]
    for topic, msgs in b.messages.items():
        a.messages.setdefault(topic, []).extend(msgs)
    a.message_count += b.message_count
    starts = [x for x in (a.start_ns, b.start_ns) if x is not None]
    ends = [x for x in (a.end_ns, b.end_ns) if x is not None]
    a.start_ns, a.end_ns = (min(starts) if starts else None), (max(ends) if ends else None)
    a.truncated = a.truncated or b.truncated
    return a


def _read_string(buf, pos):
    (n,) = struct.unpack_from('<I', buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode('utf8', 'replace'), pos + 4 + n


def _scan_mcap(file, wanted):
    """Read an MCAP file record by record from the start, up to the last complete record."""
    out = BagContents(path=file.parent, storage='mcap')
    size = file.stat().st_size
    if size < 8:
        raise BagError(f'{file}: empty or cut before the MCAP header (0 messages recorded)')
    with file.open('rb') as fh:
        buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            if buf[:8] != MCAP_MAGIC:
                raise BagError(f'{file}: not an MCAP file (bad magic)')
            schemas, channels, complete = {}, {}, False
            for op, start, end in _mcap_frames(buf, 8, size):
                if op == 0x06:
                    try:
                        records = _chunk_records(buf, start, end)
                    except Exception:   # a damaged chunk ends the readable part
                        break
                    _mcap_records(records, 0, len(records), schemas, channels, out, wanted)
                elif op in (0x03, 0x04, 0x05):
                    _mcap_record(buf, op, start, end, schemas, channels, out, wanted)
                elif op in (0x0F, 0x02):
                    complete = True
                    break
        finally:
            buf.close()
    out.truncated = not complete
    return out


def _chunk_records(buf, start, end):
    # Chunk: start u64, end u64, uncompressed size u64, crc u32, compression str, records (u64 len + bytes)
    pos = start + 28
    compression, pos = _read_string(buf, pos)
    (n,) = struct.unpack_from('<Q', buf, pos)
    data = bytes(buf[pos + 8:pos + 8 + n])
    if compression == 'zstd':
        try:
            from compression import zstd
        except ImportError:
            from backports import zstd
        data = zstd.decompress(data)
    elif compression == 'lz4':
        from lz4.frame import decompress
        data = decompress(data)
    elif compression:
        raise BagError(f'unknown MCAP chunk compression {compression!r}')
    return data


def _mcap_frames(buf, pos, end):
    """(opcode, body start, body end) of each whole record (opcode u8, length u64, body) from pos on,
    up to the first one that runs past end."""
    while pos + 9 <= end:
        op = buf[pos]
        (length,) = struct.unpack_from('<Q', buf, pos + 1)
        body, nxt = pos + 9, pos + 9 + length
        if nxt > end:
            return
        yield op, body, nxt
        pos = nxt


def _mcap_records(buf, pos, end, schemas, channels, out, wanted):
    for op, body, nxt in _mcap_frames(buf, pos, end):
        _mcap_record(buf, op, body, nxt, schemas, channels, out, wanted)


def _mcap_record(buf, op, body, nxt, schemas, channels, out, wanted):
    """One schema, channel or message record (its body is buf[body:nxt]); other records are skipped."""
    if op == 0x03:       # schema: id u16, name, encoding, data (u32 len)
        (sid,) = struct.unpack_from('<H', buf, body)
        name, p = _read_string(buf, body + 2)
        encoding, p = _read_string(buf, p)
        data, _ = _read_string(buf, p)
        schemas[sid] = (name, encoding, data)
    elif op == 0x04:     # channel: id u16, schema id u16, topic, encoding, metadata map
        cid, sid = struct.unpack_from('<HH', buf, body)
        topic, p = _read_string(buf, body + 4)
        _encoding, p = _read_string(buf, p)
        qos = ''
        (mlen,) = struct.unpack_from('<I', buf, p)
        q, mend = p + 4, p + 4 + mlen
        while q < mend:
            key, q = _read_string(buf, q)
            value, q = _read_string(buf, q)
            if key == 'offered_qos_profiles':
                qos = value
        name, encoding, data = schemas.get(sid, ('', 'ros2msg', ''))
        channels[cid] = topic
        if topic not in {c.topic for c in out.connections}:
            out.connections.append(ConnInfo(topic, name, data, encoding, '', 0, qos))
        if wanted is None or topic in wanted:
            out.messages.setdefault(topic, [])
    elif op == 0x05:     # message: channel u16, sequence u32, log time u64, publish time u64, data
        (cid,) = struct.unpack_from('<H', buf, body)
        (stamp,) = struct.unpack_from('<Q', buf, body + 6)
        topic = channels.get(cid)
        if topic is not None:
            out.message_count += 1
            out.start_ns = stamp if out.start_ns is None else min(out.start_ns, stamp)
            out.end_ns = stamp if out.end_ns is None else max(out.end_ns, stamp)
            for conn in out.connections:
                if conn.topic == topic:
                    conn.count += 1
                    break
            if wanted is None or topic in wanted:
                out.messages[topic].append((stamp, bytes(buf[body + 22:nxt])))


def _scan_sqlite(file, wanted):
    """Read the committed part of a .db3 (a hot journal from a killed writer is rolled back)."""
    out = BagContents(path=file.parent, storage='sqlite3')
    conn = None
    try:
        try:
            conn = sqlite3.connect(f'file:{file}?mode=ro', uri=True)
            conn.execute('SELECT count(*) FROM topics').fetchone()
        except sqlite3.Error:
            if conn is not None:
                conn.close()
            conn = sqlite3.connect(str(file))   # needs write access to roll back the cut transaction
        defs = {}
        try:
            defs = {t: (e, d) for t, e, d in conn.execute(
                'SELECT topic_type, encoding, encoded_message_definition FROM message_definitions')}
        except sqlite3.Error:
            pass
        ids = {}
        for tid, name, msgtype, qos in conn.execute(
                'SELECT id, name, type, offered_qos_profiles FROM topics'):
            enc, data = defs.get(msgtype, ('ros2msg', ''))
            ids[tid] = name
            out.connections.append(ConnInfo(name, msgtype, data, enc, '', 0, qos))
            if wanted is None or name in wanted:
                out.messages.setdefault(name, [])
        counts = dict(conn.execute('SELECT topic_id, count(*) FROM messages GROUP BY topic_id'))
        for c in out.connections:
            c.count = counts.get(next(k for k, v in ids.items() if v == c.topic), 0)
        row = conn.execute('SELECT count(*), min(timestamp), max(timestamp) FROM messages').fetchone()
        out.message_count, out.start_ns, out.end_ns = row[0], row[1], row[2]
        keep = [k for k, v in ids.items() if wanted is None or v in wanted]
        if keep:
            marks = ','.join('?' * len(keep))
            for tid, stamp, data in conn.execute(
                    f'SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({marks}) '
                    'ORDER BY timestamp, id', keep):
                out.messages[ids[tid]].append((stamp, bytes(data)))
    except sqlite3.Error as err:
        raise BagError(f'{file}: not a readable sqlite3 bag ({err})') from None
    finally:
        if conn is not None:
            conn.close()
    out.truncated = False
    return out


# --------------------------------------------------------------------------------------------
# Streaming (tools/play)
# --------------------------------------------------------------------------------------------

class BagStream:
    """A bag's connections and its messages in stamp order, streamed (for playback).

    A complete bag (metadata.yaml readable by rosbags) is streamed from the file each pass, so an
    image bag needs no more memory than a chunk. A bag cut short (no metadata.yaml, or a storage
    file rosbags cannot read) is salvaged by read_bag's scan into memory once (note says so) and
    served from there on every pass.
    """

    def __init__(self, path, topics=None):
        self.path = Path(path)
        self.wanted = None if topics is None else set(topics)
        self._salvaged = None
        self.info = None
        if self.path.is_dir() and (self.path / 'metadata.yaml').is_file():
            try:
                self.info = self._complete_info()
            except BagError:
                raise
            except Exception:   # cut or damaged: salvage below
                self.info = None
        if self.info is None:
            self._salvage()

    @property
    def truncated(self):
        return self.info.truncated

    @property
    def note(self):
        return self.info.note

    def _complete_info(self):
        from rosbags.rosbag2 import Reader
        with Reader(self.path) as reader:
            conns = [ConnInfo(c.topic, c.msgtype, c.msgdef.data, c.msgdef.format, c.digest, c.msgcount,
                              getattr(c.ext, 'offered_qos_profiles', '')) for c in reader.connections]
            meta = getattr(getattr(reader, 'storage', None), 'metadata', None)
            out = BagContents(path=self.path, storage=_storage_name(self.path), connections=conns,
                              custom_data=dict(getattr(meta, 'custom', None) or {}))
            out.message_count = reader.message_count
            if reader.message_count:
                out.start_ns, out.end_ns = reader.start_time, reader.end_time - 1
        return out

    def _salvage(self):
        bag = read_bag(self.path, self.wanted)
        import heapq
        per_topic = [[(s, t, raw) for s, raw in sorted(msgs, key=lambda m: m[0])]
                     for t, msgs in bag.messages.items()]
        self._salvaged = list(heapq.merge(*per_topic, key=lambda m: m[0]))
        bag.messages = {}
        self.info = bag

    def messages(self, topics=None, start_ns=None):
        """Yield (topic, stamp_ns, raw bytes) in stamp order, from start_ns on."""
        keep = set(topics) if topics is not None else self.wanted
        if self._salvaged is not None:
            for stamp, topic, raw in self._salvaged:
                if (keep is None or topic in keep) and (start_ns is None or stamp >= start_ns):
                    yield topic, stamp, raw
            return
        from rosbags.rosbag2 import Reader
        with Reader(self.path) as reader:
            select = [c for c in reader.connections if keep is None or c.topic in keep]
            if not select:
                return
            for conn, stamp, raw in reader.messages(connections=select, start=start_ns):
                yield conn.topic, stamp, bytes(raw)
