"""The paper's protocol through faults, at full length (the suite's tests/agent/test_protocol.py does the
same scaled down): a kill -9 of each node in turn, or the protocol process itself killed and resumed.

    scripts/with-env python bench/faults_protocol.py kills  OUT [--seed 0] [--compare BASE]
    scripts/with-env python bench/faults_protocol.py resume OUT [--seed 0] [--compare BASE]

``kills``: SIGKILL of q_agent in train, virtual_fish_display in learned, fish_sim in stay_at_edge and
q_agent again in no_stimulus, each 3 s after the protocol's line that ends the phase before (so inside
the next one). ``resume``: the protocol SIGKILLed 5 s after learned ended, then ``--resume OUT``.
``--compare BASE``: a protocol folder of the same seed without faults; says whether every recorded
agent/step (every field) and the analysis are the same. Last lines: exit code, gaps, phases, each
condition's difference / Welch p / Bhattacharyya distance, and the comparison.
"""

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from fish_core import agent_step
from fishrig_tools import bagio
from fishrig_tools.protocol import kill_run_process

ROOT = Path(__file__).resolve().parents[1]

PROTOCOL = str(ROOT / 'tools' / 'protocol')
# each trigger is a line the protocol prints; the kill lands 3 s later, inside the next phase
KILLS = [('protocol: graph running', 'lib/q_agent/agent_node'),
         ('protocol: phase train:', 'lib/virtual_fish_display/display_node'),
         ('protocol: phase learned:', 'lib/fish_sim/sim_node'),
         ('protocol: phase stay_at_edge:', 'lib/q_agent/agent_node')]
PHASES = ('train', 'learned', 'stay_at_edge', 'no_stimulus')


def steps(run):
    rows = []
    for phase in PHASES:
        for _, m in bagio.read_bag(run / phase).deserialize('/agent/step'):
            rows.append((phase, m.header.stamp.sec, m.header.stamp.nanosec,
                         *[repr(v) for v in agent_step.from_message(m).values()]))
    return rows


def conditions(run):
    res = json.loads((run / 'analysis' / 'results.json').read_text())['conditions']
    return {k: {kk: vv for kk, vv in v.items() if kk not in ('run_info', 'bag')} for k, v in res.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('what', choices=['kills', 'resume'])
    ap.add_argument('out', type=Path)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--compare', type=Path, help='a protocol folder of the same seed without faults')
    args = ap.parse_args()
    cmd = [PROTOCOL, '--out', str(args.out), '--seed', str(args.seed), '--no-progress']
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if args.what == 'kills':
        plan = list(KILLS)
        for line in proc.stdout:
            sys.stdout.write(line)
            if plan and plan[0][0] in line:
                time.sleep(3.0)
                print(f'faults: killed {plan[0][1]} ({kill_run_process(args.out, plan[0][1])}) at '
                      f'{time.monotonic() - t0:.1f} s', flush=True)
                plan.pop(0)
        rc = proc.wait(600)
    else:
        for line in proc.stdout:
            sys.stdout.write(line)
            if 'protocol: phase learned:' in line:
                time.sleep(5.0)
                proc.send_signal(signal.SIGKILL)
                print(f'faults: protocol SIGKILLed at {time.monotonic() - t0:.1f} s', flush=True)
                break
        proc.wait(30)
        rc = subprocess.run([PROTOCOL, '--resume', str(args.out), '--no-progress'], timeout=900).returncode
    meta = json.loads((args.out / 'protocol.json').read_text())
    print(f'faults: exit code {rc}, {time.monotonic() - t0:.1f} s wall')
    for gap in meta.get('gaps', []):
        print(f"faults: gap in {gap['phase']}: {gap['cause']}, back after {gap['restarted_after_s']} s, "
              f"{gap['steps_lost']} step(s) lost")
    print('faults: phases ' + ', '.join(f"{p['phase']} {p['steps']} ({p['missed_boundaries']} missed)"
                                        for p in meta['phases']))
    for name, c in conditions(args.out).items():
        print(f"faults: {name}: difference {c['difference']:+.3f}, Welch p {c['welch_p']:.2g}, "
              f"Bhattacharyya {c['bhattacharyya']:.3f}")
    if args.compare:
        a, b = steps(args.compare), steps(args.out)
        first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), None)
        print(f'faults: against {args.compare}: {len(a)} vs {len(b)} recorded steps, identical: {a == b} '
              f'(first difference at row {first}); analysis identical: '
              f'{conditions(args.compare) == conditions(args.out)}')
    return rc


if __name__ == '__main__':
    sys.exit(main())
