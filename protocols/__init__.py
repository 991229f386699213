"""The wire of tcr-fleet: message Structs, key expressions and the codec (DESIGN.md, layers).

This layer imports only the standard library and msgspec: never numpy, zenoh or ``fleet``.
Everything each module lists in its ``__all__`` is re-exported here.
"""

from protocols import codec, errors, keys, messages
from protocols.codec import *  # noqa: F403
from protocols.errors import *  # noqa: F403
from protocols.keys import *  # noqa: F403
from protocols.messages import *  # noqa: F403

__all__ = [*codec.__all__, *errors.__all__, *keys.__all__, *messages.__all__]
