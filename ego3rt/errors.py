"""The one exception type a user sees: a one-line message naming what was wrong."""


class UserError(Exception):
    """Bad input from a user (file, field, argument): the CLI prints ``error: <message>`` and exits 2.

    The message is one line and names the file, field or argument and what was expected.
    """

    exit_code = 2
