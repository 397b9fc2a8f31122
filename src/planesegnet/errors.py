"""Errors with a message meant for the user: the CLI prints them on one line, without a traceback."""


class PlaneSegError(Exception):
    """A user-facing error; the message names the bad file or argument."""


class InputError(PlaneSegError, ValueError):
    """Bad input data: unreadable image, wrong format, mismatched sizes..."""


class ModelFileError(PlaneSegError, ValueError):
    """A file that is not a PlaneSegNet model file."""
