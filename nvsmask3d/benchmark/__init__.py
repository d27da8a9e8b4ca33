"""``nvsmask3d benchmark``: train and evaluate every scene of a dataset over a grid of evaluation settings.

``grid`` parses the configurations (and holds the paper's table presets), ``jobs`` is the per-scene worker with its
resumable results, ``launchers`` runs the workers through submitit (locally or on SLURM), ``tables`` pools the
results into the paper's tables and the ablation plot, ``live`` is the rich live table. See
``docs/method.md#evaluation-protocol`` for what the numbers are.
"""
