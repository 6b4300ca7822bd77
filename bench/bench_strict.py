"""Strict lockstep (fish_sim speedup: max) against the paced 25x clock, in the same run.

Runs tools/protocol three times: the paper's protocol (4500 recorded + 360 rest steps) in strict
lockstep on `sim`, a shortened protocol at the paced 25x (its rate is what counts), and a shortened
strict run on `sim-image` (camera render and tracker in the loop). While each runs, the CPU time of
every graph process is sampled from /proc, so the figures say what bounds the rate.

    source env.sh && python bench/bench_strict.py [--paced-scale 0.2] [--image-scale 0.05] [--set N.P=V]
    source env.sh && python bench/bench_strict.py --compare-schools 3 [--compare-scale 0.25]
    source env.sh && python bench/bench_strict.py --image-only [--compare-env FISHRIG_SIM_IMAGE_FAST=0]

Last lines: steps per wall second of each run, the ratio strict / 25x, the whole strict protocol's
wall time, and each process's share of CPU during the strict run. ``--set`` goes to every run
(e.g. ``--set fish_sim.school_model=ibm``). ``--compare-schools R`` instead runs strict `sim` R times
with each school model, alternating (the centroid model, then the individual-based school of 5
fish), and prints both medians and their ratio: on a shared host the rate drifts by up to 2x within
an hour, so only runs side by side compare. ``--image-only`` runs only the strict sim-image run (with
``--compare-env``: sim-image runs, alternating); every run also prints fish_sim's wall per step
(FISHRIG_SIM_TIMELINE: the boundary's answers, the display's frames, its own output).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROLES = {'sim_node': 'fish_sim', 'display_node': 'display', 'agent_node': 'q_agent',
         'tracker_node': 'tracker', 'fishrig_tools.protocol': 'protocol'}
TICK = os.sysconf('SC_CLK_TCK')
EXECUTORS = ('single', 'events')        # fish_node.executor's FISHRIG_EXECUTOR values


def _run_pids(run_dir, protocol_pid):
    """(role, pid) of this run's processes: tools/protocol marks each with FISHRIG_RUN=<its folder>, so
    other graphs on the machine (another engineer's tests) are not counted."""
    marker = f'FISHRIG_RUN={Path(run_dir).resolve()}'.encode()
    out = []
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
            environ = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
        except OSError:
            continue
        if marker not in environ and int(pid) != protocol_pid:
            continue
        out += [(role, pid) for key, role in ROLES.items() if key in cmd]
    return out


def _counters(pid):
    """(CPU seconds of the whole process, voluntary, involuntary context switches of its threads)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    switches = [0, 0]
    for task in os.listdir(f'/proc/{pid}/task'):
        try:
            for line in Path(f'/proc/{pid}/task/{task}/status').read_text().splitlines():
                if line.startswith('voluntary_ctxt_switches'):
                    switches[0] += int(line.split()[1])
                elif line.startswith('nonvoluntary_ctxt_switches'):
                    switches[1] += int(line.split()[1])
        except OSError:             # a thread that ended between the listing and the read
            continue
    return ((int(fields[11]) + int(fields[12])) / TICK, *switches)


class CpuSampler(threading.Thread):
    """Samples every 0.5 s the counters of each of the run's processes: ``series`` holds
    (monotonic time, {(role, pid): (cpu s, voluntary, involuntary)})."""

    def __init__(self, run_dir, protocol_pid):
        super().__init__(daemon=True)
        self.run_dir, self.protocol_pid = run_dir, protocol_pid
        self.series, self.stop_flag = [], threading.Event()
        self.pids, self.pids_at = [], 0.0

    def run(self):
        while not self.stop_flag.wait(0.5):
            now = time.monotonic()
            if now - self.pids_at > 2.0:        # the /proc scan is dearer than the counters
                self.pids, self.pids_at = _run_pids(self.run_dir, self.protocol_pid), now
            sample = {}
            for key in self.pids:
                try:
                    sample[key] = _counters(key[1])
                except OSError:     # the process ended
                    continue
            self.series.append((now, sample))

    def totals(self):
        """CPU seconds by role at each process's last sample (start-up included)."""
        last = {}
        for _, sample in self.series:
            last.update(sample)
        by_role = {}
        for (role, _), counters in last.items():
            by_role[role] = by_role.get(role, 0.0) + counters[0]
        return by_role

    def steady_rates(self, start=0.3, end=0.9):
        """Per role: (CPU s, voluntary, involuntary switches) per wall second between the samples at
        ``start`` and ``end`` of the series, for the processes alive at both."""
        if len(self.series) < 4:
            return {}
        (t0, a), (t1, b) = self.series[int(start * (len(self.series) - 1))], \
            self.series[int(end * (len(self.series) - 1))]
        rates = {}
        for key in a.keys() & b.keys():
            delta = [(y - x) / (t1 - t0) for x, y in zip(a[key], b[key])]
            old = rates.get(key[0], [0.0, 0.0, 0.0])
            rates[key[0]] = [o + d for o, d in zip(old, delta)]
        return rates


def run_protocol(out, *args, env=None):
    timeline = Path(f'{out}.timeline.json')        # fish_sim's StepTimeline (where its wall time goes)
    env = {'FISHRIG_SIM_TIMELINE': str(timeline), **(env or {})}
    t0 = time.monotonic()
    proc = subprocess.Popen([str(ROOT / 'tools' / 'protocol'), '--out', str(out), '--no-progress',
                             '--no-analysis', '--cache-dir', str(ROOT / 'runs' / 'cache'), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **env})
    sampler = CpuSampler(out, proc.pid)
    sampler.start()
    stdout, stderr = proc.communicate()
    wall = time.monotonic() - t0
    sampler.stop_flag.set()
    sampler.join()
    if proc.returncode != 0:
        print(stdout[-3000:] + stderr[-3000:], file=sys.stderr)
        raise SystemExit(f'bench_strict: tools/protocol {" ".join(args)} failed')
    meta = json.loads((Path(out) / 'protocol.json').read_text())
    steps = sum(p['steps'] for p in meta['phases'])
    phase_wall = sum(p['wall_s'] for p in meta['phases'])
    missed = sum(p['missed_boundaries'] for p in meta['phases'])
    return {'steps': steps, 'phase_wall': phase_wall, 'rate': steps / phase_wall, 'wall': wall,
            'missed': missed, 'cpu': sampler.totals(), 'steady': sampler.steady_rates(),
            'load': os.getloadavg()[0],
            'timeline': json.loads(timeline.read_text()) if timeline.exists() else None}


SCHOOLS = {'centroid': [], 'ibm': ['--set', 'fish_sim.school_model=ibm', '--set', 'fish_sim.n_fish=5']}


def compare_schools(rounds, scale, sets):
    """Strict sim runs of both school models, alternating; prints each run and the medians' ratio."""
    rates = {name: [] for name in SCHOOLS}
    with tempfile.TemporaryDirectory(prefix='bench_strict_') as tmp:
        for i in range(rounds):
            for name, extra in SCHOOLS.items():
                r = run_protocol(Path(tmp) / f'{name}{i}', '--config', 'sim', '--speedup', 'max',
                                 '--seed', '3', '--steps-scale', str(scale), *extra, *sets)
                rates[name].append(r['rate'])
                print(f'{name:9s} run {i + 1}: {r["steps"]} steps, {r["rate"]:6.1f} steps/s, '
                      f'{r["missed"]} boundaries missed, CPU (s) ' + ', '.join(
                          f'{role} {sec:.1f}' for role, sec in sorted(r['cpu'].items())), flush=True)
    med = {name: sorted(v)[len(v) // 2] for name, v in rates.items()}
    print(f'strict sim, median steps per wall second: centroid {med["centroid"]:.1f}, '
          f'ibm (5 fish) {med["ibm"]:.1f}')
    print(f'ratio ibm / centroid: {med["ibm"] / med["centroid"]:.2f}')


def compare_executors(rounds, scale, sets):
    """Strict sim runs on each executor, alternating; prints each run, then per executor the medians
    of steps/s, CPU ms and context switches per step by process, and the ratio events / single."""
    variants = {kind: {'FISHRIG_EXECUTOR': kind} for kind in EXECUTORS}
    compare_variants(variants, rounds, scale, sets, 'events', 'single')


def compare_variants(variants, rounds, scale, sets, new, old, config='sim'):
    """Strict runs of ``config`` for each variant (name -> environment), alternating; prints each run,
    then per variant the medians of steps/s, CPU ms and context switches per step by process, and the
    ratio of ``new`` to ``old``."""
    runs = {name: [] for name in variants}
    with tempfile.TemporaryDirectory(prefix='bench_strict_') as tmp:
        for i in range(rounds):
            for name, env in variants.items():
                r = run_protocol(Path(tmp) / f'{name}{i}', '--config', config, '--speedup', 'max',
                                 '--seed', '3', '--steps-scale', str(scale), *sets, env=env)
                runs[name].append(r)
                print(f'{name:6s} run {i + 1}: {r["steps"]} steps, {r["rate"]:6.1f} steps/s, '
                      f'{r["missed"]} boundaries missed, load {r["load"]:.1f}; per step '
                      + _per_step_text(r) + _timeline_text(r), flush=True)
    med = {name: _median_run(v) for name, v in runs.items()}
    for name in variants:
        print(f'{name:6s} median: {med[name]["rate"]:6.1f} steps per wall second; per step '
              + _per_step_text(med[name]))
    loads = [r['load'] for v in runs.values() for r in v]
    print(f'load average (1 min) over the runs: {min(loads):.1f}-{max(loads):.1f} on {os.cpu_count()} cores')
    print(f'ratio {new} / {old}: {med[new]["rate"] / med[old]["rate"]:.2f} steps/s, '
          f'{_all_cpu_ms(med[new]) / _all_cpu_ms(med[old]):.2f} CPU per step')


def _per_step(r):
    """role -> (CPU ms, voluntary, involuntary switches) per step, from the run's steady rates."""
    return {role: (cpu * 1e3 / r['rate'], vol / r['rate'], invol / r['rate'])
            for role, (cpu, vol, invol) in r['steady'].items()}


def _per_step_text(r):
    per = _per_step(r)
    switches = sum(v[1] + v[2] for v in per.values())
    return ', '.join(f'{role} {ms:.1f} ms {vol:.0f}+{inv:.0f} sw'
                     for role, (ms, vol, inv) in sorted(per.items())) \
        + f'; all {_all_cpu_ms(r):.1f} ms {switches:.0f} sw'


def _timeline_text(r):
    """fish_sim's wall ms per step: waiting for the boundary's answers, for the display's frames, and
    its own output work (fish_sim.core.StepTimeline)."""
    tl = r.get('timeline')
    if not tl:
        return ''
    return (f'; fish_sim wall per step: answers {tl["answers_ms_per_step"]:.1f} ms, display frames '
            f'{tl["frame_wait_ms_per_step"]:.1f} ms, own output {tl["output_ms_per_step"]:.1f} ms '
            f'(of {1e3 / r["rate"]:.1f} ms)'
            + (f', {tl["backgrounds_reused"]} of {tl["ticks"]} backgrounds reused'
               if tl.get('backgrounds_reused') is not None else ''))


def _all_cpu_ms(r):
    return sum(v[0] for v in _per_step(r).values())


def _median_run(runs):
    """The run of median rate (an odd count; the lower middle of an even one)."""
    return sorted(runs, key=lambda r: r['rate'])[(len(runs) - 1) // 2]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--paced-scale', type=float, default=0.2, help='steps-scale of the 25x run (default 0.2)')
    p.add_argument('--image-scale', type=float, default=0.05, help='steps-scale of the sim-image run (0.05)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='a parameter for every run (tools/protocol --set)')
    p.add_argument('--compare-schools', type=int, default=0, metavar='R',
                   help='instead: R strict sim runs of each school model, alternating, and their ratio')
    p.add_argument('--compare-scale', type=float, default=0.25,
                   help='steps-scale of the --compare-schools and --executors runs (default 0.25)')
    p.add_argument('--executors', type=int, nargs='?', const=2, default=0, metavar='R',
                   help='instead: R strict sim runs (default 2) on each executor, alternating, and '
                        'their ratio (CPU ms and context switches per step by process)')
    p.add_argument('--compare-env', metavar='NAME=VALUE',
                   help='instead: strict sim runs with NAME=VALUE in the environment (before) and without '
                        '(after), alternating, --rounds of each, and their ratio')
    p.add_argument('--rounds', type=int, default=3, help='rounds of --compare-env (default 3)')
    p.add_argument('--image-only', action='store_true',
                   help='only the sim-image run (--image-scale); with --compare-env: sim-image runs '
                        '(steps-scale --image-scale) instead of sim')
    args = p.parse_args(argv)
    # a domain of its own (as tools/soak): two benches at once on one fixed domain saw each other's steps
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randrange(101, 200)))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    sets = [a for s in args.set for a in ('--set', s)]
    if args.compare_schools:
        return compare_schools(args.compare_schools, args.compare_scale, sets)
    if args.executors:
        return compare_executors(args.executors, args.compare_scale, sets)
    if args.compare_env:
        name, _, value = args.compare_env.partition('=')
        if args.image_only:
            return compare_variants({'before': {name: value}, 'after': {}}, args.rounds, args.image_scale,
                                    sets, 'after', 'before', config='sim-image')
        return compare_variants({'before': {name: value}, 'after': {}}, args.rounds, args.compare_scale,
                                sets, 'after', 'before')
    if args.image_only:
        return compare_variants({'image': {}}, 1, args.image_scale, sets, 'image', 'image',
                                config='sim-image')
    with tempfile.TemporaryDirectory(prefix='bench_strict_') as tmp:
        tmp = Path(tmp)
        strict = run_protocol(tmp / 'strict', '--config', 'sim', '--speedup', 'max', '--seed', '3', *sets)
        paced = run_protocol(tmp / 'paced', '--config', 'sim', '--speedup', '25', '--seed', '3',
                             '--steps-scale', str(args.paced_scale), *sets)
        image = run_protocol(tmp / 'image', '--config', 'sim-image', '--speedup', 'max', '--seed', '3',
                             '--steps-scale', str(args.image_scale), *sets)
    for name, r in (('strict sim', strict), ('paced 25x sim', paced), ('strict sim-image', image)):
        print(f'{name:18s} {r["steps"]:5d} steps in {r["phase_wall"]:7.1f} s of phases '
              f'({r["wall"]:.1f} s with start-up and shut-down): {r["rate"]:6.1f} steps/s, '
              f'{r["missed"]} boundaries missed')
    busy = strict['cpu']
    total = sum(busy.values())
    print('strict sim CPU (s) by process: ' + ', '.join(
        f'{role} {sec:.1f} ({sec / strict["wall"] * 100:.0f}% of a core)'
        for role, sec in sorted(busy.items()))
        + f'; all {total:.1f} s in {strict["wall"]:.1f} s wall on {os.cpu_count()} cores')
    print(f'strict: {strict["rate"]:.1f} steps per wall second (paper protocol {strict["wall"]:.1f} s wall)')
    print(f'paced 25x: {paced["rate"]:.1f} steps per wall second')
    print(f'ratio strict / 25x: {strict["rate"] / paced["rate"]:.2f}')
    print(f'strict sim-image: {image["rate"]:.1f} steps per wall second')


if __name__ == '__main__':
    main()
