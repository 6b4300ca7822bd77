"""The bags tools/record writes open in the ROS tools people use: read with the `mcap` library (not
rosbags) and every message decoded with the schema stored in the file (mcap-ros2-support), for every
storage option, and for MCAP bags cut short by SIGKILL (read up to the last flushed chunk)."""

import os
import signal
import sqlite3
import time
from pathlib import Path

import pytest
from helpers import testpub
from helpers.testpub import expected_agent_step, plain, same

from fishrig_tools import bagio

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.graph, pytest.mark.timeout(180)]
PUB = testpub.COMMAND
VARIANTS = {'mcap': ['--storage', 'mcap'], 'mcap_zstd': ['--storage', 'mcap', '--compression', 'zstd'],
            'sqlite3': ['--storage', 'sqlite3'], 'mcap_killed': ['--storage', 'mcap'],
            'mcap_zstd_killed': ['--storage', 'mcap', '--compression', 'zstd']}


def check_message(topic, msg):
    if topic == '/agent/step':
        m = plain(msg)
        assert same(m, expected_agent_step(m['step'])), m
    elif topic == '/school/centroid':
        assert msg.point.x == pytest.approx(((msg.header.stamp.sec - 1000) % 100) / 100)
    elif topic == '/camera/image_raw':
        assert (msg.width, msg.height, msg.encoding) == (2, 2, 'mono8') and len(set(msg.data)) == 1
    elif topic == bagio.RUN_INFO_TOPIC:
        assert msg.data.startswith('{')


def read_mcap_stream(path):
    """Every message of an MCAP file, in file order, decoded with its stored schema (streaming reader:
    needs no summary, so it reads a file cut after its last complete chunk)."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory
    factory = DecoderFactory()
    schemas, channels, decoders, out = {}, {}, {}, []
    with open(path, 'rb') as fh:
        try:
            for rec in StreamReader(fh, skip_magic=False, emit_chunks=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    schema = schemas[rec.schema_id]
                    assert schema.encoding == 'ros2msg' and schema.name and schema.data, schema
                    decoders[rec.id] = factory.decoder_for(rec.message_encoding, schema)
                elif isinstance(rec, Message):
                    out.append((channels[rec.channel_id].topic, decoders[rec.channel_id](rec.data)))
            complete = True
        except EndOfFile:
            complete = False
    return out, complete


def test_every_storage_option_and_a_killed_bag_decode_with_their_stored_schemas(processes, tmp_path):
    recs = {}
    for name, opts in VARIANTS.items():
        recs[name] = processes.start([str(ROOT / 'tools' / 'record'), '--out', str(tmp_path / name),
                                      '--images', '--status-period', '0', '--discovery-period', '0.3',
                                      '--flush-period', '0.5', '--topics', '/agent/step', '/school/centroid',
                                      '/camera/image_raw', *opts],
                                     name=f'record {name}')
    for rec in recs.values():
        rec.wait_for_output('record: recording to', timeout=60)
    pubs = [processes.start(PUB + ['--topic', '/agent/step', '--forever', '--rate', '100',
                                   '--wait-subscribers', '5']),
            processes.start(PUB + ['--topic', '/school/centroid', '--type', 'point', '--forever',
                                   '--rate', '50', '--wait-subscribers', '5']),
            processes.start(PUB + ['--topic', '/camera/image_raw', '--type', 'image', '--forever',
                                   '--rate', '20', '--wait-subscribers', '5'])]
    for p in pubs:
        p.wait_for_output('publishing', timeout=60)
    time.sleep(3.0)
    for name, rec in recs.items():
        if name.endswith('_killed'):
            os.killpg(rec.proc.pid, signal.SIGKILL)
            rec.proc.wait(10)
        else:
            assert rec.stop(signal.SIGINT) == 0, rec.output
    for p in pubs:
        p.stop()

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    for name in VARIANTS:
        bag = tmp_path / name
        files = sorted(p.name for p in bag.iterdir() if p.suffix in ('.mcap', '.db3'))
        assert files == [f'{name}.{"db3" if name == "sqlite3" else "mcap"}'], files   # one file per bag
        ours = bagio.read_bag(bag)
        if name == 'sqlite3':
            # sqlite3 read through its own path: the stored definitions, the stored CDR rows
            from mcap.records import Schema
            factory = DecoderFactory()
            con = sqlite3.connect(f'file:{bag / files[0]}?mode=ro', uri=True)
            defs = {t: (e, d) for t, e, d in con.execute(
                'SELECT topic_type, encoding, encoded_message_definition FROM message_definitions')}
            topics = {i: (n, t, f) for i, n, t, f in con.execute(
                'SELECT id, name, type, serialization_format FROM topics')}
            dec = {}
            for tid, (topic, msgtype, fmt) in topics.items():
                enc, text = defs[msgtype]
                assert enc == 'ros2msg' and text and fmt == 'cdr'
                dec[tid] = factory.decoder_for('cdr', Schema(id=tid, name=msgtype, encoding=enc,
                                                             data=text.encode()))
            decoded = [(topics[tid][0], dec[tid](data)) for tid, data in
                       con.execute('SELECT topic_id, data FROM messages ORDER BY timestamp, id')]
            con.close()
        elif name.endswith('_killed'):
            assert not (bag / 'metadata.yaml').exists()
            decoded, complete = read_mcap_stream(bag / files[0])
            assert not complete and ours.truncated
        else:
            with open(bag / files[0], 'rb') as fh:
                reader = make_reader(fh, decoder_factories=[DecoderFactory()])
                summary = reader.get_summary()
                assert summary is not None and summary.statistics.message_count == ours.message_count
                if name == 'mcap_zstd':
                    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
                for ch in summary.channels.values():
                    sc = summary.schemas[ch.schema_id]
                    assert sc.encoding == 'ros2msg' and sc.data and ch.message_encoding == 'cdr'
                    assert 'offered_qos_profiles' in ch.metadata
                decoded = [(ch.topic, msg) for _, ch, _, msg in reader.iter_decoded_messages()]
            streamed, complete = read_mcap_stream(bag / files[0])
            assert complete and len(streamed) == len(decoded)
        assert len(decoded) == ours.message_count, name
        counts = {}
        for topic, msg in decoded:
            check_message(topic, msg)
            counts[topic] = counts.get(topic, 0) + 1
        assert counts.get('/agent/step', 0) > 10 and counts.get('/camera/image_raw', 0) > 2, (name, counts)
