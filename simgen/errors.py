"""The one error type that reaches users: a one-line message and exit code 2."""


class UserError(Exception):
    """Bad input from the user (flag, preset, dataset, path). The CLI prints it and exits 2."""

    exit_code = 2
