"""The wire: TinyOS 2.x serial frames, the ten SNAP messages, the serial transport, the stop-and-wait link and the relay client."""
