"""The one exception type a user is meant to read."""


class InputError(Exception):
    """A user's mistake: bad config, bad CSV, unreachable pose, solve that failed.

    The message is a single line that names the file, the row or key, and what is wrong, so that
    the CLI can print it as it is and exit non-zero, without a traceback.
    """

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))
