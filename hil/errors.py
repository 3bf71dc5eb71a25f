"""Errors a user can fix. The CLI prints them as one line and exits with code 2."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in what the user asked for: a bad file, value, bus name or option."""


class BusDown(UserError):
    """The bus went down mid-run and did not come back in time: one line, exit code 4."""


class ConfigError(UserError):
    """A configuration file is unreadable or invalid; the message names file and key."""

    def __init__(self, path: object, where: str, message: str):
        self.path = str(path)
        self.where = where
        prefix = f"{self.path}: {where}: " if where else f"{self.path}: "
        super().__init__(prefix + message)
