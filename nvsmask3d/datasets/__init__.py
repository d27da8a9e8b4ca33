"""Datasets: one folder per dataset (its dataparser, its readers, its :class:`DatasetProfile`) and the registry of
profiles (:mod:`nvsmask3d.datasets.registry`). This is the nerfstudio edge of the data side: the plain formats the
dataparsers read and write are in :mod:`nvsmask3d.data`, which imports no nerfstudio.

Importing this package is cheap (profiles only); a dataparser module imports nerfstudio.
"""
