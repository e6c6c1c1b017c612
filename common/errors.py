"""The one error type that means "the user's input is wrong".

run.py prints such an error as one line and exits with code 2; anything else is a bug and
keeps its traceback.
"""


class UserError(ValueError):
    """Bad input from the user: names the input and what was expected."""
