"""The harness's command groups, ``s2i sim`` and ``s2i bench`` (entry points of the ``s2i.commands`` group)."""
