"""skinframe over Zenoh: the key layout (:mod:`.keys`), session configuration
(:mod:`.session`) and the client that sees every daemon on a Zenoh network (:mod:`.client`).
The daemon's side is the ``zenoh`` transport kind (``skinframe_plugins.zenoh``).

Needs the ``zenoh`` extra: ``pip install 'skinframe[zenoh]'`` (the ``eclipse-zenoh`` package).
"""
