"""The plain formats of nvsmask3d: files to tensors and records, and back (atomic writes). No nerfstudio here: the
dataparsers, which are nerfstudio's edge, live in :mod:`nvsmask3d.datasets`, one folder per dataset."""
