"""Errors raised by hidem, and the one choke point that turns a core status into them."""

from __future__ import annotations

__all__ = ["HidemError", "HidemInstabilityError", "call_core", "shown"]


def shown(value) -> str:
    """``repr`` of a value for a message, with NumPy scalars and arrays as the plain
    numbers and lists they hold (``-0.001``, not ``np.float64(-0.001)``)."""
    tolist = getattr(value, "tolist", None)
    if callable(tolist) and type(value).__module__ == "numpy":
        return repr(tolist())
    if isinstance(value, (list, tuple)):
        parts = ", ".join(shown(v) for v in value)
        return f"[{parts}]" if isinstance(value, list) else \
            f"({parts}{',' if len(value) == 1 else ''})"
    return repr(value)

#: status codes of the Fortran core (fortran/hidem_errors.f90)
ERR_INPUT, ERR_UNSTABLE, ERR_MEMORY, ERR_IO, ERR_STATE = 1, 2, 3, 4, 5


class HidemError(RuntimeError):
    """An error reported by the hidem core or refused by the Python layer.

    Attributes
    ----------
    code : int
        The core's status code (1 input, 2 unstable, 3 memory, 4 I/O, 5 state), or 0 when
        the Python layer raised it.
    """

    def __init__(self, message: str, code: int = 0):
        super().__init__(message)
        self.code = code


class HidemInstabilityError(HidemError):
    """The run diverged: a non-finite value or an overlap beyond the guard's limit.

    The message says at which step, for which particles, and what would fix it. The
    simulation's state is that of the failed step; restart from a checkpoint or a
    snapshot taken before.
    """


def call_core(fn, *args):
    """Call a core wrapper whose last two results are (ierr, errmsg); raise on error.

    Returns the remaining results (a single value, a tuple, or None).
    """
    out = fn(*args)
    if not isinstance(out, tuple):
        out = (out,)
    *values, ierr, errmsg = out
    if ierr != 0:
        text = errmsg.decode(errors="replace") if isinstance(errmsg, bytes) else str(errmsg)
        text = text.strip()
        if ierr == ERR_UNSTABLE:
            raise HidemInstabilityError(text, ierr)
        if ierr == ERR_INPUT:
            err = HidemError(text, ierr)
            raise err
        raise HidemError(text, ierr)
    if not values:
        return None
    if len(values) == 1:
        return values[0]
    return tuple(values)
