"""The executor a fishrig node spins on: rclpy's ``SingleThreadedExecutor`` or its C++ events executor.

``FISHRIG_EXECUTOR=single|events`` chooses, for every fish_node process started with it (tools/graph,
tools/protocol and the tests pass their environment on). An environment variable and not a ROS
parameter: the executor is how a process runs, not what a node does (a seed gives the same steps on
either), it must be known before the node is built, and one setting reaches every node of a graph
without a row in each node's parameter table. A bad value ends the node with one line naming the
variable (exit code 2).

``single`` (``rclpy.executors.SingleThreadedExecutor``) rebuilds the node's wait set in Python for
every message it takes; ``events`` (``rclpy.experimental.EventsExecutor``, C++) is called by the
middleware for each message and timer and only enters Python for the callback itself.

Two things of rclpy 7.1's events executor shape the events loop:

- it must never spin without a deadline: ``spin()`` and ``spin_once()`` with no timeout ran no
  callback at all here, kept a core busy (30-60 % here, 93 % in issue 20's test) and did not stop
  on SIGTERM. The loop spins in slices of ``SPIN_SLICE`` s, until a future the stop guard completes:
  its done callback, in the guard's thread, stops the spin at once.
- a callback that raises is logged by it as FATAL with its stack, then the spin ends with the
  exception. So that a node ends the same way on either executor (``quiet_exceptions`` quiet, any
  other exception one traceback), the node's callbacks are wrapped: the first exception is kept,
  the spin stopped, and the exception raised again in the main thread once the spin has returned.
- it cannot wait on guard conditions ("Guard conditions not supported"): a node that has one (the
  Foxglove server's wake-up from its web thread) spins on the single-threaded executor instead.
"""

from __future__ import annotations

import functools
import os
import time

from .parameters import StartupError

#: FISHRIG_EXECUTOR=single|events: the executor of every fish_node process
EXECUTOR_ENV = 'FISHRIG_EXECUTOR'
EXECUTORS = ('single', 'events')
#: events since issue 20: the golden runs, tests/closed_loop and tests/robustness pass on it, at about 0.6x
#: the CPU per step of strict lockstep (docs/performance.md)
DEFAULT_EXECUTOR = 'events'
#: s: the events executor's longest wait before the loop looks at the context again
SPIN_SLICE = 1.0
#: s: the longest events spin of ``spin_for`` between two of its caller's checks
EVENTS_TURN = 0.1


def chosen_executor(environ=os.environ) -> str:
    """``FISHRIG_EXECUTOR``'s value (``DEFAULT_EXECUTOR`` when unset or empty), or StartupError."""
    value = environ.get(EXECUTOR_ENV, '').strip() or DEFAULT_EXECUTOR
    if value not in EXECUTORS:
        raise StartupError(f'bad environment variable {EXECUTOR_ENV}: {value!r} is not one of '
                           f'{", ".join(EXECUTORS)}')
    return value


class Spinner:
    """The executor ``node`` spins on (``kind``: one of EXECUTORS). ``spin_until(guard)``: until a
    StopGuard requests the stop or the context shuts down (fish_node.run); ``spin_for(seconds)``:
    for a while (a loop of its own: tools/protocol's driver); ``release()`` detaches the executor
    before the node is destroyed."""

    def __init__(self, node, kind: str):
        self.node = node
        self.kind = 'single' if kind == 'events' and any(True for _ in node.guards) else kind
        if self.kind != kind:
            node.get_logger().debug('spinning on the single-threaded executor: the events executor '
                                    'cannot wait on the guard conditions this node has')
        self.failure = self.stop = None
        if self.kind == 'events':
            from rclpy.experimental import EventsExecutor
            from rclpy.task import Future
            self.executor = EventsExecutor()
            # a future of no executor runs its done callbacks where it is completed (the guard's
            # thread, or a callback that failed), and the executor's one stops the spin (thread-safe)
            self.stop = Future()
            self._guard_callbacks()
        else:
            from rclpy.executors import SingleThreadedExecutor
            self.executor = SingleThreadedExecutor()
        self.executor.add_node(node)

    def spin_until(self, guard):
        import rclpy
        if self.kind == 'single':
            # a guard condition of the node: triggering it (thread-safe) makes spin_once return
            wake = self.node.create_guard_condition(lambda: None)
            guard.on_stop(lambda: _trigger(wake))
            while not guard.requested.is_set() and rclpy.ok():
                self.executor.spin_once()
            return
        guard.on_stop(self._stop)
        while not self.stop.done() and rclpy.ok():
            self._events(self.executor.spin_until_future_complete, self.stop, timeout_sec=SPIN_SLICE)

    def spin_for(self, seconds: float, check=None, turn: float = 0.02):
        """Run callbacks for ``seconds`` (a loop of its own: tools/protocol's driver), calling
        ``check()`` (which may raise: a Ctrl-C seen) at least every ``turn`` s on ``single``, every
        ``EVENTS_TURN`` s on ``events``, which runs every callback of that time in one call into C++
        (the single-threaded executor returns after each)."""
        end = time.monotonic() + seconds
        if self.kind == 'events':
            while True:
                if check is not None:
                    check()
                left = end - time.monotonic()
                if left <= 0:
                    return
                self._events(self.executor.spin_until_future_complete, self.stop,
                             timeout_sec=min(left, EVENTS_TURN))
        while True:
            if check is not None:
                check()
            # the same timeout every turn: rclpy's executor keeps its ready-callback generator (one
            # wait, every ready callback) only while spin_once's arguments stay the same; a new
            # timeout each turn rebuilt the wait set for every message
            left = end - time.monotonic()
            self.executor.spin_once(timeout_sec=turn if left >= turn else max(0.0, left))
            if time.monotonic() >= end:
                return

    def _events(self, spin, *args, **kwargs):
        """``spin(...)`` of the events executor; the exception a wrapped callback kept is raised."""
        try:
            spin(*args, **kwargs)
        except BaseException:
            if self.failure is None:
                raise
        if self.failure is not None:
            raise self.failure

    def _stop(self):
        if not self.stop.done():
            self.stop.set_result(True)

    def _guard_callbacks(self):
        """Wrap the callbacks of the node's timers, subscriptions and services, and of those it
        creates later (the executor reads an entity's ``callback`` at each event)."""
        node = self.node
        for entity in (*node.timers, *node.subscriptions, *node.services):
            self._guard(entity)
        for create in ('create_timer', 'create_subscription', 'create_service'):
            setattr(node, create, self._guarded_create(getattr(node, create)))

    def _guarded_create(self, create):
        @functools.wraps(create)
        def guarded_create(*args, **kwargs):
            return self._guard(create(*args, **kwargs))
        return guarded_create

    def _guard(self, entity):
        # rclpy 7.1's events executor passes a (message, info) callback ONE argument, the pair
        unpack = getattr(entity, '_callback_type', None) is not None and \
            entity._callback_type == entity.CallbackType.WithMessageInfo
        entity.callback = self._guarded(entity.callback, unpack)
        return entity

    def _guarded(self, callback, unpack):
        # functools.wraps keeps the signature: the executor passes a TimerInfo only to a timer
        # callback that takes an argument, and a subscription keeps its callback type
        @functools.wraps(callback)
        def guarded(*args):
            try:
                return callback(*args[0]) if unpack and len(args) == 1 else callback(*args)
            except BaseException as err:
                if self.failure is None:
                    self.failure = err
                self._stop()
                # a service's (request, response): the executor still sends a response
                return args[1] if len(args) == 2 else None
        return guarded

    def release(self):
        """The events executor keeps the node's entities in use (their handles entered) until it
        is shut down: before ``destroy_node()``, so they are destroyed then, not at exit."""
        if self.kind == 'events' and self.executor is not None:
            self.executor.shutdown(timeout_sec=0.5)


def _trigger(guard_condition):
    try:
        guard_condition.trigger()
    except Exception:   # already destroyed: the node is on its way out anyway
        pass
