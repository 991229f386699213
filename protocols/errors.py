"""The one exception of the wire layer (STYLE.md 8).

``protocols`` imports only the standard library and msgspec, so it cannot derive from
``fleet.errors.TcrError``; code above this layer that wants one ``except`` for both catches
``(TcrError, ProtocolError)``.
"""

__all__ = ["ProtocolError"]


class ProtocolError(Exception):
    """A payload, key expression or id is invalid.

    The message is one line that names the field or byte at fault, for example
    ``pose.v_mps: expected float <= 10.0`` or ``robot id 'a/b': '/' not allowed ...``.
    Raised ``from`` the msgspec error that caused it, where there is one.
    """
