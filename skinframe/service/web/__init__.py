"""The live dashboard: an aiohttp server on the daemon's event loop, and its page (``static/``)."""
