"""`bayescal acquire` (not built yet)."""

from ..errors import BayescalError


def add_arguments(parser):
    """Add the verb's options."""
    parser.add_argument("rest", nargs="*")


def run(args):
    """Run the verb."""
    raise BayescalError("'acquire' is not built yet")
