"""Message classes by type name: ``message_class('pkg/msg/Type')``, what
rosidl_runtime_py.utilities.get_message does (that package is not among the wheels this project
installs). The recorder, tools/play, the protocol's driver and the Foxglove server look types up here.
"""

import importlib


class UnknownMessageType(ValueError):
    """A type name that names no installed message class (the message says which)."""


def message_class(msgtype):
    """'pkg/msg/Type' -> the generated Python class; UnknownMessageType (a ValueError) if there is none."""
    try:
        pkg, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError) as err:
        raise UnknownMessageType(f'unknown message type {msgtype!r} (expected pkg/msg/Type of a built '
                                 f'package: {err})') from None
