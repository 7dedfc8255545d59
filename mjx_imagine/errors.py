"""The library's input errors: what a user can fix. The command line turns each into exit status 2
and its message as one line (cli.bad_input); the library never exits."""


class InputError(ValueError):
    """Input the user can fix; the message is shown as is."""


class TerrainError(InputError):
    """A terrain name, file or description that cannot be used."""


class MemoryFileError(InputError):
    """A favourite-motions file that cannot be used."""


class RobotError(InputError):
    """A robot name or MJCF file outside the robot contract (docs/robots.md)."""


class TaskError(InputError):
    """A task name that cannot be used."""
