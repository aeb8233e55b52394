"""The studies: one runner (``runner``: folders, locks, workers, resumable files) and one module per
study (``sweep``: Monte Carlo sweeps, and ``paper``, ``noise``, ``loop``, ``adaptive``)."""
