"""Full-screen output of display frames with pygame/SDL (no rclpy).

``SDL_VIDEODRIVER=dummy`` (the tests) gives an invisible window that behaves the same.
"""

import os


class WindowError(RuntimeError):
    """The window cannot be opened (message names the parameter, e.g. monitor)."""


class Window:
    def __init__(self, size, monitor=0, fullscreen=True, caption='fishrig virtual fish'):
        os.environ.setdefault('PYGAME_HIDE_SUPPORT_PROMPT', '1')
        import pygame

        self.pg = pygame
        pygame.display.init()
        count = pygame.display.get_num_displays()
        if not 0 <= monitor < count:
            pygame.display.quit()
            raise WindowError(f'bad parameter monitor: {monitor} is not a monitor index (this machine '
                              f'has {count} display(s): 0..{count - 1})')
        flags = pygame.FULLSCREEN if fullscreen else 0
        pygame.display.set_caption(caption)
        self.size = tuple(int(s) for s in size)
        self.screen = pygame.display.set_mode(self.size, flags, display=monitor)
        pygame.mouse.set_visible(False)
        self.desktop_size = tuple(pygame.display.get_desktop_sizes()[monitor])

    def show(self, frame_bgr):
        """Draw one BGR frame (h, w, 3) uint8; returns False when the user asked to quit (Esc, q,
        window closed)."""
        pg = self.pg
        for event in pg.event.get():
            if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key in (pg.K_ESCAPE, pg.K_q)):
                return False
        h, w = frame_bgr.shape[:2]
        surface = pg.image.frombuffer(frame_bgr.data, (w, h), 'BGR')
        self.screen.blit(surface, (0, 0))
        pg.display.flip()
        return True

    def close(self):
        self.pg.display.quit()
