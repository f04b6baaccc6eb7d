"""The bus's size bounds: what a message may be (the wire format refuses more) and what a
link reassembles (the transport drops more). Apart from both so that either can be
imported without the other (`formation status` needs the transport, not the codec)."""

MAX_PAYLOAD = 1 << 16  # bytes; a sensing message of 50 agents in 3D is about 4 KiB

# Bytes a link reassembles at most: the wire's own bound with room for the key and headers,
# and for an oversized message to arrive and be counted by `wire.decode` (docs/security.md).
MAX_MESSAGE = 4 * MAX_PAYLOAD
