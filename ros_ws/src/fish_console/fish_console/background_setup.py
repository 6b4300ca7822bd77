"""The background from the page (no rclpy; tools/background's procedure): the per-pixel median of
camera frames taken with the display paused, previewed, written only when confirmed."""

from __future__ import annotations

from fish_core.image import FrameError

from . import frames
from .router import ControlError


class BackgroundSetup:
    def __init__(self, bench):
        self.bench = bench
        self.state, self.port = bench.state, bench.port

    def background_capture(self, data: dict) -> dict:
        from fish_vision.background import median_background

        n, every = data.get('frames', 30), data.get('every', 5)
        pause = data.get('pause_display', True)
        if not (isinstance(n, int) and not isinstance(n, bool) and 3 <= n <= 200
                and isinstance(every, int) and not isinstance(every, bool) and 1 <= every <= 100):
            raise ControlError('frames must be 3..200 and every 1..100 (whole numbers)')
        if not isinstance(pause, bool):
            raise ControlError('pause_display must be true or false')
        path = self.bench.background_path()
        if pause:
            self.port.set_params('virtual_fish_display', {'paused': True})
            self.bench.sleep(1.0)  # a display frame or two without fish before capturing
        try:
            raw = self.bench.collect(n, every, 30.0 + n * every * 0.5)
        finally:
            if pause:
                try:
                    self.port.set_params('virtual_fish_display', {'paused': False})
                except ControlError as err:
                    self.port.warning(f'could not resume the display: {err}')
        try:
            bg = median_background([self.port.decode(d)[0] for d in raw])
        except FrameError as err:
            raise ControlError(f'no background from these frames: {err}', 422) from None
        size = [int(bg.shape[1]), int(bg.shape[0])]
        pid = self.bench.pend('background', image=bg, preview=frames.encode_jpeg(bg, 960, 85)[0], path=path)
        self.state.setup['background'] = {'id': pid, 'path': path, 'frames': n, 'every': every, 'size': size}
        return {'id': pid, 'path': path, 'size': size, 'frames': n}

    def background_confirm(self, data: dict) -> dict:
        from fish_vision.background import save_background

        item = self.bench.take_pending(data, 'background')
        save_background(item['path'], item['image'])
        self.port.info(f'background written to {item["path"]} (confirmed in the page)')
        self.state.setup.pop('background', None)
        msg = f'wrote {item["path"]}' + self.bench.reread({'background_file': item['path']},
                                                          'the tracker re-read it')
        return {'message': msg}


POSTS = (
    ('/api/background/capture', 'background_capture'),
    ('/api/background/confirm', 'background_confirm'),
)
