"""The system's description: what every stage checks its inputs against (``validation``)."""
