"""The sweep engine on a real dask cluster (issue 19, item 6): a `dask scheduler` and two `dask worker`
processes on 127.0.0.1, one worker SIGKILLed while a task of `tools/sim_study --quick --scheduler`
runs on it; the results equal a local `--jobs 2` run's and name the task that ran again. Also the
engine's options: one engine at a time, bad ones exit 2 naming them."""

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from fishrig_tools import sim_study

ROOT = Path(__file__).resolve().parents[2]
QUICK = ['--quick', '--no-progress', '--no-q-tables']


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _start(cmd, log):
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _first_attempt_on(client, pid, proc, timeout):
    """Wait until the sweep's engine logged an attempt of some task in the worker of ``pid``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        for topic, events in client.get_events().items():
            if topic.startswith('fishrig-sweep-') and any(m['pid'] == pid for _, m in events):
                return True
        time.sleep(0.05)
    return False


@pytest.mark.timeout(600)
def test_a_worker_killed_mid_sweep_loses_nothing(tmp_path):
    from distributed import Client
    address = f'tcp://127.0.0.1:{_free_port()}'
    log = open(tmp_path / 'dask.log', 'w')
    procs = [_start(['dask', 'scheduler', '--host', '127.0.0.1', '--port', address.rsplit(':', 1)[1],
                     '--no-dashboard'], log)]
    try:
        procs += [_start(['dask', 'worker', address, '--host', '127.0.0.1', '--nthreads', '1', '--no-nanny',
                          '--no-dashboard', '--name', f'w{i}'], log) for i in range(2)]
        victim = procs[1]
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
            sweep = subprocess.Popen([str(ROOT / 'tools' / 'sim_study'), *QUICK, '--scheduler', address,
                                      '--out', str(tmp_path / 'dask')], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
            procs.append(sweep)
            assert _first_attempt_on(client, victim.pid, sweep, timeout=300), 'no task ever started on w0'
            os.kill(victim.pid, signal.SIGKILL)
            out, err = sweep.communicate(timeout=400)
        assert sweep.returncode == 0, err
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        log.close()
    assert sim_study.main(QUICK + ['--jobs', '2', '--out', str(tmp_path / 'local')]) == 0
    there, here = (json.loads((tmp_path / d / 'results.json').read_text()) for d in ('dask', 'local'))
    assert there['rows_by_variant'] == here['rows_by_variant']
    assert there['engine'] == f'dask scheduler {address}' and here['sweep']['retried'] == []
    retried = there['sweep']['retried']
    assert retried, there['sweep']
    for r in retried:
        assert r['attempts'] >= 2 and r['lost_with'] and r['task'].startswith(('learned', 'heuristic'))
    assert 'Tasks re-run:' in (tmp_path / 'dask' / 'report.md').read_text()


@pytest.mark.parametrize('args, message', [
    (['--jobs', '2', '--cluster', 'local:2'], '--cluster and --jobs'),
    (['--cluster', 'local:0'], '--cluster'),
    (['--scheduler', '127.0.0.1:8786'], '--scheduler'),
])
def test_one_engine_named_on_bad_options(args, message, tmp_path):
    proc = subprocess.run([str(ROOT / 'tools' / 'sim_study'), '--out', str(tmp_path / 'x'),
                           '--no-progress'] + args, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and message in err[0] and 'Traceback' not in proc.stderr


def test_small_tasks_go_to_dask_in_units_each_large_one_in_its_own():
    from fishrig_tools import sweep
    costs = [10 ** 7] * 12 + [10 ** 6] * 12 + [10 ** 4] * 60
    order = sorted(range(len(costs)), key=lambda i: -costs[i])
    units = sweep.batches(order, costs, workers=2)
    assert [i for u in units for i in u] == order                     # every task once, in cost order
    limit = sum(costs) / (2 * sweep.BATCH_SHARE)
    assert all(len(u) == 1 or sum(costs[i] for i in u) <= limit for u in units)
    assert [costs[u[0]] for u in units[:24]] == costs[:24]           # the large ones each start a unit
    assert len(units) < len(costs) // 2
    assert sweep.batches([0, 1, 2], [1, 1, 1], workers=2) == [[0], [1], [2]]   # equal costs: one each
