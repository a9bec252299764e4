"""The ``phrikit`` command line (typer); the entry point is :func:`phrikit.cli.main.main`."""
