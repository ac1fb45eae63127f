"""Live views of a running graph (Foxglove's WebSocket protocol)."""
