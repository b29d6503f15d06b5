"""The one exception type the CLI turns into a one-line message (exit code 2)."""


class AlterError(Exception):
    """A problem the user can fix: the message names the file or key, what is wrong and the fix."""
