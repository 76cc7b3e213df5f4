"""Typer commands; thin: parse, call the library, print."""

import sys

# Cache bytecode even where PYTHONDONTWRITEBYTECODE is set (as pip and uv do at install time):
# otherwise every command recompiles torch, SB3 and the simulators from source.
sys.dont_write_bytecode = False
