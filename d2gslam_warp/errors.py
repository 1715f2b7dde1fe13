"""The one exception type for bad user input (files, folders, config keys)."""


class InputError(Exception):
    """User data or configuration that cannot be used.

    The message is a single line that names the offending file, folder or config key. The CLI
    prints it as ``d2gslam: error: <message>`` and exits with status 2, without a traceback.
    """
