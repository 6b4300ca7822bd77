"""What the page reads on demand (no rclpy, no token): the agent's Q table and a snapshot of the
newest camera, mask or display frame with the overlays drawn in."""

from __future__ import annotations

from . import overlay
from .qtable import PolicyError, QTableError, policy_view, read_table
from .router import ControlError, bytes_response, json_response, refuse
from .workbench import resolve_path

SNAPSHOT_CHANNELS = ('camera', 'display', 'mask')


class Views:
    def __init__(self, bench):
        self.state, self.port = bench.state, bench.port

    def qtable(self) -> dict:
        params = self.port.agent_params
        if not params:
            raise ControlError('q_agent has not answered yet (parameters checkpoint, q_table)', 503)
        if params.get('policy') == 'ppo':       # the learned mode acts from a PPO policy, not the table
            try:
                return policy_view(resolve_path(params.get('policy_file') or ''))
            except PolicyError as err:
                raise ControlError(str(err), 422) from None
        paths = [resolve_path(params.get(k) or '') for k in ('checkpoint', 'q_table')]
        step = self.state.step
        st = (step['w_real'], step['w_virtual']) if step and (step['w_virtual'] or 0) >= 0 else None
        try:
            table = read_table(paths, st)
        except QTableError as err:
            raise ControlError(str(err), 422) from None
        if table is None:
            raise ControlError('the agent has no Q table file (checkpoint and q_table are empty or absent)',
                               404)
        return table

    def snapshot_png(self, channel: str, layers) -> bytes:
        import cv2

        got = self.port.newest(channel)
        if got is None:
            raise ControlError(f'no {channel} frame yet', 404)
        img = got[0]
        st = self.state
        cal = st.calibration
        if cal is not None and channel in ('camera', 'mask') and layers:
            prims = overlay.primitives(overlay.ViewMap.camera(cal, (img.shape[1], img.shape[0])),
                                       int((st.step or {}).get('num_cells') or 10), st.step,
                                       st.centroid[:2] if st.centroid else None,
                                       st.virtual[:2] if st.virtual else None)
            img = overlay.draw(img, prims, [x for x in layers if x in overlay.LAYERS])
        ok, buf = cv2.imencode('.png', img)
        if not ok:
            raise ControlError('the snapshot could not be encoded', 500)
        return buf.tobytes()


# --- its routes (router.py) -----------------------------------------------------------------------
def _qtable(request, controller):
    return json_response({'ok': True, 'table': controller.qtable()})


def _snapshot(request, controller):
    channel = request.query_params.get('channel', 'camera')
    if channel not in SNAPSHOT_CHANNELS:
        return refuse('channel must be camera, display or mask', 400)
    layers = [x for x in request.query_params.get('layers', '').split(',') if x]
    return bytes_response(controller.snapshot_png(channel, layers), 'image/png')


READS = ('qtable', 'snapshot_png')
GETS = (('/api/qtable', _qtable), ('/api/snapshot.png', _snapshot))
