"""The project's one exception type for errors a user can cause, and the 'did you mean' of its messages."""

from __future__ import annotations

import difflib
from typing import Iterable


class UnderclothError(Exception):
    """Bad input or an impossible request: the message names the file and the fix."""


def closest(word: str, choices: Iterable[str]) -> str | None:
    """The choice a misspelt word most likely meant (difflib's ratio at least 0.6), or None."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return close[0] if close else None
