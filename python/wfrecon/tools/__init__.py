"""The tools around the physics: Monte Carlo studies (``study``, with the paper's
``paper`` and the optimal-reconstruction ``noise_study``), the side-by-side benchmarks
(``bench``) and the ``wfrecon`` command (``cli``: parse, read, call the library, write)."""
