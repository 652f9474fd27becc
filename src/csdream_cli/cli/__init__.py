"""The ``csdream`` command line (Typer)."""
