"""The project's one exception type for errors a user can cause."""


class UnderclothError(Exception):
    """Bad input or an impossible request: the message names the file and the fix."""
