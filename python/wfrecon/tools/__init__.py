"""The tools around the physics: Monte Carlo studies (``study``, with the paper's
``paper`` and the optimal-reconstruction ``noise_study``) and the ``wfrecon`` command (``cli``: parse, read,
call the library, write; ``wfrecon bench`` runs benches/compare.py of a source checkout)."""
