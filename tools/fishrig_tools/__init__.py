"""fishrig's offline tools (see tools/README.md). Each tool is `tools/<name>` ->
`fishrig_tools.<name>.main`."""

import os as _os

if _os.environ.get('FISHRIG_STOP_EARLY') is not None:
    # started by a tools/ wrapper: a Ctrl-C during the imports is a quiet stop (fish_node.early)
    import fish_node.early  # noqa: F401
