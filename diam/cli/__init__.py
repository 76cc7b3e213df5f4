"""Typer commands; thin: parse, call the library, print."""
