"""Exceptions raised by the library for bad user input.

The CLI turns :class:`InputError` into a one-line message and exit status 2.
"""


class InputError(ValueError):
    """Bad input (file, array or parameter). ``str(err)`` is a single line for the user."""
