"""The golden run: a short strict-lockstep protocol (golden_protocol.yaml, seed 7) and its every agent/step.

  scripts/with-env python tests/golden/golden.py --update     # re-run it and rewrite golden_steps.csv
  scripts/with-env python tests/golden/golden.py --check      # re-run it and compare (what the test does)
  ... --school ibm                                            # the same for golden_steps_ibm.csv
  ... --school sim-image                                      # golden_steps_image.csv (see below)

golden_steps.csv holds one row per step of the recorded phases (in order) with every AgentStep field,
floats written exactly (repr), so a behaviour change shows in review as a diff of this file. The
individual-based school's run (fish_sim school_model ibm, 5 fish) has its own file, golden_steps_ibm.csv.
The `sim-image` graph's (fish_sim renders each tick's camera frame from the display's, the real tracker
measures it) runs a shorter protocol, golden_protocol_image.yaml, into golden_steps_image.csv: it was
written with FISHRIG_SIM_IMAGE_FAST=0, the sim-image loop before issue 20's overlap of rendering and
drawing, so the test holds the faster loop to the old one's steps.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from fish_core import agent_step

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PROTOCOL = HERE / 'golden_protocol.yaml'
EXPECTED = HERE / 'golden_steps.csv'
#: school model -> (its golden file, what tools/protocol adds for it)
SCHOOLS = {
    'centroid': (EXPECTED, ()),
    'ibm': (HERE / 'golden_steps_ibm.csv',
            ('--set', 'fish_sim.school_model=ibm', '--set', 'fish_sim.n_fish=5')),
    'sim-image': (HERE / 'golden_steps_image.csv',
                  ('--config', 'sim-image', '--protocol', str(HERE / 'golden_protocol_image.yaml'))),
}
SEED = 7
PHASES = ('train', 'learned', 'stay_at_edge', 'no_stimulus')
FIELDS = ('phase', 'stamp', *agent_step.FIELDS)   # the csv's columns


def run_protocol(out: Path, cache: Path, extra=(), env=None,
                 school='centroid') -> subprocess.CompletedProcess:
    extra_school = SCHOOLS[school][1]
    protocol = () if '--protocol' in extra_school else ('--protocol', str(PROTOCOL))
    cmd = [str(ROOT / 'tools' / 'protocol'), *protocol, '--speedup', 'max',
           '--seed', str(SEED), '--out', str(out), '--cache-dir', str(cache), '--no-progress',
           *extra_school, *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)


def _text(v) -> str:
    if isinstance(v, float):
        return 'nan' if math.isnan(v) else repr(v)
    if isinstance(v, bool):
        return 'true' if v else 'false'
    return str(v)


def step_rows(run_dir: Path) -> list[dict]:
    from fishrig_tools import bagio
    rows = []
    for phase in PHASES:
        bag = bagio.read_bag(Path(run_dir) / phase)
        for _, m in bag.deserialize('/agent/step'):
            row = {'phase': phase, 'stamp': f'{m.header.stamp.sec}.{m.header.stamp.nanosec:09d}'}
            row.update({f: _text(v) for f, v in agent_step.from_message(m).items()})
            rows.append(row)
    return rows


def to_csv(rows) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS, lineterminator='\n')
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def read_expected(school='centroid') -> list[dict]:
    with open(SCHOOLS[school][0], newline='') as fh:
        return list(csv.DictReader(fh))


def first_difference(expected: list[dict], got: list[dict]) -> str | None:
    """None when equal, else one sentence: the first step that differs and how."""
    for i, (a, b) in enumerate(zip(expected, got)):
        if a != b:
            fields = [f for f in FIELDS if a.get(f) != b.get(f)]
            how = '; '.join(f'{f}: expected {a.get(f)}, got {b.get(f)}' for f in fields)
            return f'row {i} (phase {a["phase"]}, step {a["step"]}) differs: {how}'
    if len(expected) != len(got):
        return (f'{len(got)} steps instead of {len(expected)} '
                f'(equal up to step {min(len(expected), len(got))})')
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--update', action='store_true', help='rewrite golden_steps.csv from a fresh run')
    g.add_argument('--check', action='store_true', help='compare a fresh run with golden_steps.csv')
    p.add_argument('--school', choices=tuple(SCHOOLS), default='centroid',
                   help="fish_sim's school model (ibm: golden_steps_ibm.csv; sim-image: the camera "
                        "graph, golden_steps_image.csv)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='fishrig-golden-') as tmp:
        proc = run_protocol(Path(tmp) / 'run', Path(tmp) / 'cache', ['--no-analysis'], school=args.school)
        if proc.returncode != 0:
            print(proc.stdout + proc.stderr, file=sys.stderr)
            return 1
        rows = step_rows(Path(tmp) / 'run')
    expected = SCHOOLS[args.school][0]
    if args.update:
        expected.write_text(to_csv(rows))
        print(f'wrote {expected} ({len(rows)} steps)')
        return 0
    diff = first_difference(read_expected(args.school), rows)
    print(diff or f'golden run: all {len(rows)} steps as expected')
    return 1 if diff else 0


if __name__ == '__main__':
    sys.exit(main())
