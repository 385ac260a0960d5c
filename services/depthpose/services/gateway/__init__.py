"""The gateway service: HTTP, WebSocket and the live viewer page over the zenoh topics."""
