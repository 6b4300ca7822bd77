"""fishrig's offline tools (see tools/README.md). Each tool is `tools/<name>` ->
`fishrig_tools.<name>.main`."""
