"""One rosbag2 bag per recorded protocol phase: the loop topics (under the run's namespace) and the run
context as /fishrig/run_info and custom metadata, written with the project's bagio writer."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

from fish_core import topics

from . import bagio

LOOP_QOS = [{'history': 'keep_last', 'depth': 10, 'reliability': 'reliable', 'durability': 'volatile'}]
RUN_INFO_QOS = [{'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
                 'durability': 'transient_local'}]


class PhaseBag:
    def __init__(self, path, storage, run_info, namespace=''):
        self.path = Path(path)
        self.writer = bagio.BagWriter(path, storage=storage, flush_period=1.0)
        self.names = {rel: topics.resolve(rel, namespace) for rel in topics.LOOP_TOPICS}
        for rel, msgtype in topics.LOOP_TOPICS.items():
            self.writer.add_topic(self.names[rel], msgtype, offers=LOOP_QOS)
        self.run_info_topic = topics.resolve(topics.RUN_INFO, namespace)
        self.writer.add_topic(self.run_info_topic, 'std_msgs/msg/String', offers=RUN_INFO_QOS)
        self.events_topic = topics.resolve(topics.EVENTS, namespace)
        self.writer.add_topic(self.events_topic, 'std_msgs/msg/String', offers=RUN_INFO_QOS)
        self.error = None           # the first write error (a full disk): the runner stops the run
        self.last_ns = 0
        self.run_info = dict(run_info)
        self.step_topic = self.names[topics.AGENT_STEP]

    def _guard(self, fn, *args):
        if self.error is not None:
            return                  # recording stopped at the first failure; the runner ends the run
        try:
            fn(*args)
        except OSError as err:
            self.error = err

    def _string(self, topic, stamp_ns, text):
        String = bagio.project_typestore().types['std_msgs/msg/String']
        self._guard(self.writer.write_message, topic, stamp_ns, String(data=text), 'std_msgs/msg/String')

    def start(self, stamp_ns):
        self.last_ns = stamp_ns
        self._string(self.run_info_topic, stamp_ns, json.dumps(self.run_info))

    def write(self, topic, stamp_ns, data):
        self.last_ns = max(self.last_ns, stamp_ns)
        self._guard(self.writer.write, topic, stamp_ns, data)

    def write_step(self, data, stamp_ns):
        self.write(self.step_topic, stamp_ns, data)

    def write_event(self, ev):
        from .events import event_text
        self._string(self.events_topic, self.last_ns, event_text(ev))

    def close(self, extra=None):
        self.run_info['end_time'] = dt.datetime.now(dt.timezone.utc).isoformat()
        if extra:
            self.run_info.update(extra)
        self.writer.set_custom_data(bagio.RUN_INFO_KEY, json.dumps(self.run_info))
        return self.writer.close()
