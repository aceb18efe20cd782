"""Foxglove: the live view node (`node`, both WebSocket subprotocols through `v1`) and the layout
for recordings and the live view (`layout`)."""
