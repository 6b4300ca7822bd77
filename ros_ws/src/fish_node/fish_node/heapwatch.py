"""The Python heap's growing allocations of a running process (tracemalloc), for memory benchmarks.

With ``FISHRIG_TRACEMALLOC_DIR`` set, :func:`start_if_asked` starts tracemalloc, takes a baseline
snapshot ``FISHRIG_TRACEMALLOC_WARMUP`` wall seconds later (default 60: start-up allocations are not
growth), and from then on every ``FISHRIG_TRACEMALLOC_EVERY`` seconds (default 60) rewrites
``DIR/<name>.<pid>.txt`` with the top 15 source lines whose allocations grew since the baseline. A
thread does it, so the file is there however the process ends (a SIGKILL too, one period late at
most). tracemalloc slows allocation and holds its own traces: for benchmarks, never in a real run.
``bench/bench_memory.py`` uses it. No rclpy here.
"""

from __future__ import annotations

import os
import threading
import time

DIR_ENV = 'FISHRIG_TRACEMALLOC_DIR'


def start_if_asked(name: str) -> bool:
    """Start watching the heap when ``FISHRIG_TRACEMALLOC_DIR`` asks for it; returns whether it did."""
    folder = os.environ.get(DIR_ENV)
    if not folder:
        return False
    import tracemalloc
    tracemalloc.start(1)
    warmup = float(os.environ.get('FISHRIG_TRACEMALLOC_WARMUP', '60'))
    every = float(os.environ.get('FISHRIG_TRACEMALLOC_EVERY', '60'))
    path = os.path.join(folder, f'{name}.{os.getpid()}.txt')
    threading.Thread(target=_watch, args=(path, warmup, every), name='heapwatch', daemon=True).start()
    return True


def _watch(path, warmup, every):
    import tracemalloc
    time.sleep(warmup)
    base = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
    t0 = time.monotonic()
    while True:
        time.sleep(every)
        now = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
        top = now.compare_to(base, 'lineno')[:15]
        lines = [f'# growth since the baseline {time.monotonic() - t0:.0f} s ago (wall); '
                 f'traced now {tracemalloc.get_traced_memory()[0] / 1e6:.2f} MB']
        lines += [f'{s.size_diff / 1024:+.1f} KiB {s.count_diff:+d} blocks  {s.traceback}' for s in top]
        tmp = path + '.tmp'
        with open(tmp, 'w') as fh:
            fh.write('\n'.join(lines) + '\n')
        os.replace(tmp, path)
