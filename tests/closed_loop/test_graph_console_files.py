"""tools/graph CONFIG --console --set fish_tracker.background_file=X: the console writes the files where
the tracker reads them (X), unless the console's own path is set too."""

from fishrig_tools.graph_config import prepare_config


def console_params(overrides):
    config = prepare_config('rig', overrides, console=True)
    return next(n for n in config['nodes'] if n['name'] == 'fish_console')['parameters']


def test_the_console_writes_where_the_tracker_reads():
    got = console_params(['fish_tracker.background_file=/tmp/day1/bg.png',
                          'fish_tracker.lut_file=/tmp/l.npz'])
    assert got['background_file'] == '/tmp/day1/bg.png' and got['lut_file'] == '/tmp/l.npz'
    assert got['calibration_file'] == 'config/calibration.yaml'          # the configuration's
    assert got['protocol_config'] == 'rig'
    own = console_params(['fish_tracker.background_file=/tmp/a.png',
                          'fish_console.background_file=/tmp/b.png'])
    assert own['background_file'] == '/tmp/b.png'
