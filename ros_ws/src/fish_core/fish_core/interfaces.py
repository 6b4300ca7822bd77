"""The project's message types for tools that read and write bags or serve schemas (no rclpy): rosbags'
ROS 2 Jazzy type store plus the project's own interfaces, registered from their .msg files found through
the ament index (share/fish_msgs/msg/*.msg), falling back to the source tree (ros_ws/src/fish_msgs/msg).
Never hand-copied definitions. Used by the recorder, the analysis, tools/play and the Foxglove server,
so a bag and a live channel carry the very same definition text and type hash.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from .provenance import repository_root

PROJECT_INTERFACE_PACKAGES = ('fish_msgs',)


def interface_dir(package: str) -> Path | None:
    """share/<package> from the ament index, else the source tree's package folder, else None."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            share = Path(get_package_share_directory(package))
            if any(share.glob('msg/*.msg')):
                return share
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    src = repository_root() / 'ros_ws' / 'src' / package
    return src if src.is_dir() else None


def types_from_package(package: str) -> dict[str, Any]:
    """Typesdict of every msg/*.msg of a package (types named <package>/msg/<Name>)."""
    from rosbags.typesys import get_types_from_msg

    base = interface_dir(package)
    if base is None:
        return {}
    typs = {}
    for path in sorted(base.glob('msg/*.msg')):
        typs.update(get_types_from_msg(path.read_text(), f'{package}/msg/{path.stem}'))
    # srv/*.srv are not registered: bags hold topics only, and rosbags' store names only msg types.
    return typs


_STORE = None
_STORE_LOCK = threading.Lock()


def project_typestore() -> Any:
    """rosbags Typestore: ROS 2 Jazzy + the project's interfaces (cached; extended on demand)."""
    global _STORE
    with _STORE_LOCK:
        if _STORE is None:
            from rosbags.typesys import Stores, get_typestore
            store = get_typestore(Stores.ROS2_JAZZY)
            for package in PROJECT_INTERFACE_PACKAGES:
                store.register(types_from_package(package))
            _STORE = store
        return _STORE


def ensure_type(store: Any, msgtype: str) -> bool:
    """Make msgtype (and what it references) known to store, from the ament index; False if impossible."""
    from rosbags.typesys import get_types_from_msg

    for _ in range(32):
        try:
            store.generate_msgdef(msgtype, ros_version=2)
            return True
        except Exception as err:   # rosbags raises KeyError/TypesysError for unknown types
            missing = _missing_type_name(err, store, msgtype)
            if missing is None:
                return False
            pkg, kind, name = (missing.split('/') + ['', '', ''])[:3]
            base = interface_dir(pkg)
            path = base / kind / f'{name}.{kind}' if base else None
            if path is None or not path.is_file() or kind != 'msg':
                return False
            try:
                store.register(get_types_from_msg(path.read_text(), missing))
            except Exception:
                return False
    return False


def _missing_type_name(err, store, msgtype):
    text = str(err.args[0]) if err.args else str(err)
    if msgtype not in store.fielddefs:
        return msgtype
    text = text.strip("'\"")
    return text if text.count('/') == 2 else None


def msgdef_and_hash(store: Any, msgtype: str) -> tuple[str, str]:
    """(concatenated .msg definition, RIHS01 type hash) as rosbag2 stores them."""
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
    return msgdef, store.hash_rihs01(msgtype)


def typestore_for_connections(connections: Any) -> Any:
    """A store that decodes a bag with the definitions the bag itself carries (falls back to the
    project's)."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    typs = {}
    for conn in connections:
        fmt, data = conn.msgdef_format, conn.msgdef
        if not data:
            continue
        try:
            if fmt == MessageDefinitionFormat.MSG or fmt == 'ros2msg':
                typs.update(get_types_from_msg(data, conn.msgtype))
            else:
                sep = '=' * 80 + '\n'
                if data.startswith(f'{sep}IDL: '):
                    for part in data.split(sep)[1:]:
                        typs.update(get_types_from_idl(part.split('\n', 1)[1]))
                else:
                    typs.update(get_types_from_idl(data))
        except Exception:   # a broken definition: use the project's one instead
            continue
    store = get_typestore(Stores.EMPTY)
    try:
        store.register(typs)
    except Exception:
        store = get_typestore(Stores.EMPTY)
    base = project_typestore()
    store.register({k: v for k, v in base.fielddefs.items() if k not in store.fielddefs})
    return store
