"""The browser viewer of a run directory: its content (content.py) and the viser server (server.py)."""
