"""The ``s2i`` command line (typer). Each command is a thin handler over the library."""
