"""One error type for everything a user can get wrong.

The CLI turns a ``DiamError`` into a single ``error: ...`` line and exit code 1, so every
message must name the problem on its own (file, key, shape, value).
"""


class DiamError(Exception):
    """A problem with the user's input or environment, reported as one line."""
