"""Run control from the page (no rclpy): the agent's mode and direction, which tank is watched,
recording, the display's pause and pattern, and protocol runs started from the page
(fish_console.protocol_runs)."""

from __future__ import annotations

from fish_core.policies import POLICIES
from fish_core.topics import normalize_namespace

from .recording import Recorder, RecordingError
from .router import ControlError, bytes_response


class RunControl:
    def __init__(self, bench, recorder: Recorder | None = None):
        self.bench = bench
        self.state, self.port = bench.state, bench.port
        self.recorder = recorder

    def set_mode(self, data: dict) -> dict:
        mode = data.get('mode', '')
        direction = data.get('direction', 0)
        if mode not in ('', *POLICIES):
            raise ControlError(f'mode must be one of {", ".join(POLICIES)} (or "" to keep it), got {mode!r}')
        if isinstance(direction, bool) or direction not in (-1, 0, 1):
            raise ControlError(f'direction must be -1, 0 or +1, got {direction!r}')
        message = self.port.set_mode(mode, int(direction))
        self.port.info(f'mode request from the page: mode={mode or "(same)"} direction={direction}: '
                       f'{message}')
        return {'message': message}

    def set_tank(self, data: dict) -> dict:
        """Watch another tank: one of the namespaces seen on the network (a namespace with agent/step,
        as tools/graph --namespace puts a whole graph there)."""
        ns = data.get('namespace')
        tanks = list(self.port.tanks())
        known = {normalize_namespace(t) for t in tanks} | {self.port.tank}
        try:
            wanted = normalize_namespace(ns) if isinstance(ns, str) else None
        except ValueError:
            wanted = None
        if wanted is None or wanted not in known:
            raise ControlError(f'unknown tank {ns!r} (tanks on the network: {", ".join(tanks) or "none"})')
        self.port.switch_tank(wanted)
        return {'namespace': wanted or '/'}

    def record(self, data: dict) -> dict:
        if self.recorder is None:
            raise ControlError('recording is not available in this console', 409)
        action = data.get('action')
        try:
            if action == 'start':
                return {'recording': self.recorder.start(data.get('label', ''), self.port.tank)}
            if action == 'stop':
                return {'recording': self.recorder.stop()}
        except RecordingError as err:
            raise ControlError(str(err), 409) from None
        raise ControlError('action must be start or stop')

    def display(self, data: dict) -> dict:
        values = {}
        if 'paused' in data:
            if not isinstance(data['paused'], bool):
                raise ControlError('paused must be true or false')
            values['paused'] = data['paused']
        if 'pattern' in data:
            if data['pattern'] not in ('none', 'aruco'):
                raise ControlError('pattern must be none or aruco')
            values['calibration_pattern'] = data['pattern']
        if not values:
            raise ControlError('give paused and/or pattern')
        self.port.set_params('virtual_fish_display', values)
        if 'paused' in values:
            self.state.set(display_paused=values['paused'])
        return {'display': values}

    # --- protocol runs started from the page (fish_console.protocol_runs) -----------------------
    def _runs(self, method: str, *args, **kw):
        """ProtocolRuns.METHOD(...), its RunError as a ControlError for the page."""
        from .protocol_runs import RunError

        if self.state.runs is None:
            raise ControlError('this console starts no protocol runs (its protocol_config is empty: '
                               'tools/graph CONFIG --console sets it)', 409)
        try:
            return getattr(self.state.runs, method)(*args, **kw)
        except RunError as err:
            raise ControlError(str(err), err.status) from None

    def protocol_start(self, data: dict) -> dict:
        from .protocol_runs import other_run

        snap = self.state.snapshot()
        st = self._runs('start', data, namespace=self.port.tank,
                        other_run=other_run(snap['protocol'], snap['protocol_age']),
                        blocked=snap['checklist']['blocked'])
        self.port.info(f'protocol run {st["run"]["name"]} started from the page ({st["run"]["protocol"]})')
        return {'message': f'started {st["run"]["protocol"]} -> {st["run"]["out"]}', 'protocol_run': st}

    def protocol_stop(self, data: dict) -> dict:
        st = self._runs('stop')
        return {'message': f'{st["run"]["name"]}: {st["run"]["state"]}', 'protocol_run': st}

    def protocol_report(self, name: str, which: str) -> tuple[bytes, str]:
        return self._runs('report_file', name, which)

    # --- the node's rounds and its stop --------------------------------------------------------
    def housekeeping(self):
        """The recorder's status on the page."""
        if self.recorder is not None:
            self.state.set(recording=self.recorder.status() if self.recorder.proc else None)

    def close(self):
        if self.recorder is not None:
            self.recorder.close()
        if self.state.runs is not None:
            self.state.runs.close()


# --- its routes (router.py) -----------------------------------------------------------------------
def _protocol_report(request, controller):
    data, kind = controller.protocol_report(request.path_params['name'], request.path_params['file'])
    return bytes_response(data, kind, {'Content-Disposition': 'inline'})


POSTS = (
    ('/api/mode', 'set_mode'),
    ('/api/tank', 'set_tank'),
    ('/api/record', 'record'),
    ('/api/display', 'display'),
    ('/api/protocol/start', 'protocol_start'),
    ('/api/protocol/stop', 'protocol_stop'),
)
READS = ('protocol_report',)
GETS = (('/api/protocol/report/{name:str}/{file:str}', _protocol_report),)
