"""The ``eddy-gym`` command line; the only package that imports all the others."""

from eddy_cli.main import main

__all__ = ["main"]
