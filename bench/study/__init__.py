"""Robustness studies: seeded Monte Carlo perturbations of the plant, run at scale, summarised and ranked.

``perturbations`` (distributions, kinds, samples) · ``loop`` (the perturbed plant and run) ·
``spec`` (the TOML study file) · ``engines`` / ``dask_engine`` (local pool, Dask) · ``store``
(Parquet) · ``driver`` (batches, progress) · ``summary`` (per controller and class) · ``report``
(leaderboard and figures). ``python -m bench robust`` is the command line.
"""
