"""Everything that crosses the bus: zenoh configs (`session`), key expressions (`keys`)
and the msgpack wire format (`wire`). Nothing outside this package builds a key string or
calls msgpack."""
