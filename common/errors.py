"""The one error type that means "the user's input is wrong".

run.py prints such an error as one line and exits with code 2; anything else is a bug and
keeps its traceback.
"""


class UserError(ValueError):
    """Bad input from the user: names the input and what was expected."""


def optional_import(module: str, message: str):
    """The optional module, or a UserError with `message` (what needs it and how to install
    it): an optional extra missing is the user's to fix, not a traceback."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise UserError(message) from None
