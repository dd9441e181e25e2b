"""The one exception users see: a message that names the file and field, and points to the fix."""


class RailError(Exception):
    """Bad input or a failed stage. The CLI prints the message alone and exits non-zero."""
