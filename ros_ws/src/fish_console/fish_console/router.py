"""The console's HTTP plumbing (no rclpy): its error, its response headers and the two kinds of
endpoint the concern modules declare, then made into Starlette routes by :func:`concern_routes`.

A concern module (run_control, tracker_tuning, background_setup, calibration_setup, classifier_setup,
views, workbench) lists its endpoints in two tables:

- ``POSTS``: (path, controller method name). Control and set-up: the Origin (if a browser sent one)
  and the token are checked first; the method gets the request's JSON object and returns a dict,
  sent back as ``{"ok": true, ...}``; a :class:`ControlError` is ``{"ok": false, "error": ...}`` with
  its status, anything else a 500 with the exception's name (and the traceback in the log).
- ``GETS``: (path, respond). Read-only, no token: ``respond(request, controller)`` returns the
  response; a ControlError is refused as above. ``READS`` names the controller methods they call.

Both run in the thread pool (the controller's methods may block on the graph). The controller is
looked up by method name (``getattr``): the console's :class:`~fish_console.control.Controller` has
every endpoint's method, and a test may give any object with those names.
"""

from __future__ import annotations

import json
import logging
import math

from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route

from .security import TOKEN_HEADER, token_ok

MAX_BODY = 64 * 1024     # bytes of a control request's JSON body
log = logging.getLogger('fish_console.server')


class ControlError(Exception):
    """A refused or failed control request: message for the user, HTTP status."""

    def __init__(self, message, status=400):
        super().__init__(message)
        self.status = status


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def dumps(obj) -> str:
    try:
        return json.dumps(obj, separators=(',', ':'), allow_nan=False)
    except ValueError:
        return json.dumps(_json_safe(obj), separators=(',', ':'), allow_nan=False)


def headers(extra=None) -> dict:
    h = {
        'Cache-Control': 'no-store',
        'X-Content-Type-Options': 'nosniff',
        'X-Frame-Options': 'DENY',
        'Referrer-Policy': 'no-referrer',
    }
    h.update(extra or {})
    return h


def refuse(message, status) -> JSONResponse:
    return JSONResponse({'ok': False, 'error': message}, status_code=status, headers=headers())


def json_response(obj) -> Response:
    return Response(dumps(obj), media_type='application/json', headers=headers())


def bytes_response(data: bytes, media_type: str, extra=None) -> Response:
    return Response(data, media_type=media_type, headers=headers(extra))


async def read_body(request) -> dict:
    raw = await request.body()
    if not raw:
        return {}
    if len(raw) > MAX_BODY:
        raise ControlError('request body too large', 413)
    try:
        data = json.loads(raw)
    except ValueError:
        raise ControlError('request body is not JSON') from None
    if not isinstance(data, dict):
        raise ControlError('request body must be a JSON object')
    return data


def control_endpoint(method, policy):
    """A control or file-writing endpoint: Origin (if a browser sent one) and token checked first."""

    async def endpoint(request: Request):
        origin = request.headers.get('origin')
        if origin is not None and not policy.origin_ok(origin, request.headers.get('host')):
            return refuse(f'origin {origin} may not control this console', 403)
        if not token_ok(policy.token, request.headers.get(TOKEN_HEADER)):
            return refuse(
                'read-only: this request needs the access token (open the URL the console printed, '
                'or paste the token in the page)',
                403,
            )
        try:
            data = await read_body(request)
            result = await run_in_threadpool(method, data)
        except ControlError as err:
            return refuse(str(err), err.status)
        except Exception as err:  # the page gets a reason, the log the traceback
            log.exception('control request %s failed', request.url.path)
            return refuse(f'{type(err).__name__}: {err}', 500)
        return json_response({'ok': True, **(result or {})})

    return endpoint


def read_endpoint(respond, controller):
    """A read-only endpoint: ``respond(request, controller)`` in the thread pool, a refusal refused."""

    async def endpoint(request: Request):
        try:
            return await run_in_threadpool(respond, request, controller)
        except ControlError as err:
            return refuse(str(err), err.status)

    return endpoint


def concern_routes(concern, controller, policy) -> list:
    """The Starlette routes of a concern module's POSTS and GETS tables."""
    routes = [Route(path, control_endpoint(getattr(controller, name), policy), methods=['POST'])
              for path, name in getattr(concern, 'POSTS', ())]
    routes += [Route(path, read_endpoint(respond, controller))
               for path, respond in getattr(concern, 'GETS', ())]
    return routes


def endpoint_names(concern) -> list:
    """The controller methods a concern module's endpoints call: its POSTS' and its READS."""
    return [name for _, name in getattr(concern, 'POSTS', ())] + list(getattr(concern, 'READS', ()))
