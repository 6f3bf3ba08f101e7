"""Developer tools, not installed: the generator of the reference tables and config files."""
