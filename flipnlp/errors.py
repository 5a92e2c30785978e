"""The one exception for a user's mistake: a bad case file, setting, argument, table or file.

Its message is one line that names what is wrong: a case-file key (``vehicle.isp_s: must be finite``) or, in
backticks, a parameter of the call that received it (```runs`: must be >= 1``). The library never names a
command-line flag; the CLI shows each backticked parameter as its own flag (``--runs: must be >= 1``).
"""


class InputError(ValueError):
    """A case file, setting, argument or input file is malformed or physically impossible (one line)."""
