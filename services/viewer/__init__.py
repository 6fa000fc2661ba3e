"""Live view: a Foxglove WebSocket server fed from the mesh (service.py) or from a recorded MCAP (replay --live).

core.py turns run messages into the /view/* channels (pure); server.py wraps foxglove-sdk; the logger writes the
same /view/* channels into every MCAP, so one layout (docs/foxglove-layout.json) opens both.
"""
