"""DockAnywhere: the method as a library (no web or queue code)."""
