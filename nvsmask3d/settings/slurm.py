"""The SLURM resources of a benchmark's jobs: an options dataclass of its own, so that the ``nvsmask3d`` command
declares ``--slurm.*`` without importing the launchers (submitit, torch)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional


@dataclass
class SlurmOptions:
    """Resources of every job of the SLURM array (--launcher slurm)."""

    partition: Optional[str] = None
    """SLURM partition (sbatch --partition); None: the cluster's default."""
    gpus_per_job: int = 1
    """GPUs per SLURM job (one scene per job)."""
    cpus_per_job: int = 8
    """CPU cores per SLURM job."""
    mem_gb: Optional[float] = 64
    """Memory per SLURM job in GB (None: the cluster's default)."""
    time_min: int = 240
    """Time limit per SLURM job in minutes; submitit requeues a job that reaches it (its work resumes)."""
    array_parallelism: int = 64
    """At most this many SLURM jobs of the array run at once."""
    extra: List[str] = field(default_factory=list)
    """A further sbatch option: KEY=VALUE (e.g. account=mylab, qos=high, constraint=a100), or a bare KEY for a flag."""
