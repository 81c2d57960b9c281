"""The protocol's one size limit that the transport needs, without the codec.

``transport.config`` sizes Zenoh's reassembly from it, and the control commands (``dynobs
swap``, ``stop``, ``status``) import the transport but never numpy or msgspec; so the number
lives here, in a module that imports nothing. ``protocol.codec`` checks at import that it is
the largest type's byte budget (``protocol/messages.py``, docs/protocol.md).
"""

from __future__ import annotations

MAX_MESSAGE_BYTES = 8 * 1024 * 1024
"""No payload of any type may be longer: the largest byte budget (``Tracks``, 8 MiB)."""
