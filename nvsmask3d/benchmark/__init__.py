"""``nvsmask3d benchmark``: train and evaluate every scene of a dataset over a grid of evaluation settings.

``grid`` parses the configurations (and holds the paper's table presets), ``spec`` is what a run does and the hashes
that decide what is done already, ``files`` the folder's status and JSON files, ``training`` and ``evaluation`` the
two steps of a scene, ``results`` its saved predictions, ``jobs`` the per-scene worker, ``processes`` ties local
workers to their command and tells a gone worker from a running one (heartbeats), ``launchers`` runs the workers
through submitit (locally or on SLURM), ``tables`` pools the results into the paper's tables and the ablation plot,
``report_html`` makes them one self-contained page (with ``thumbnails``, what CLIP saw), ``report_files`` writes them all,
``live`` is the rich live table. See ``docs/method.md#evaluation-protocol`` for what the numbers are.
"""
