"""The one exception type the command line turns into a one-line message and a non-zero exit."""


class LspeError(Exception):
    """Bad input or a failed step, said in one line that names the file, topic or field."""
