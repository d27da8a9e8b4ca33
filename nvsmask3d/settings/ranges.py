"""The allowed range of every numeric option, in one table (:data:`RANGES`), checked before any work.

Each option is named by its flag as the user types it (``--n-interp``; the fields of ``--clip.*`` and
``--slurm.*`` with their prefix). The lower bounds are what the option means (a count of views cannot be
negative); the upper bounds are sane limits well beyond what the paper and real datasets use, so that a slip of the
keyboard (``--n-interp 100000``) is one line at once instead of minutes of work or an allocation the machine
cannot hold. A value out of range is one :class:`~nvsmask3d.console.UserInputError` line naming the option, its
value and the range: ``--n-interp must be in [0, 32], got 100000``.

:func:`check_options` walks a command's (or a dataparser's) options dataclass and checks every field the table
names; the ``nvsmask3d`` command runs it on the parsed command line, the dataparsers on their configuration. No
third-party import: the command's option modules import this one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Dict

from nvsmask3d.console import UserInputError


@dataclass(frozen=True)
class Range:
    """An interval of allowed values."""

    low: float
    """Smallest allowed value (excluded when ``low_open``)."""
    high: float
    """Largest allowed value (included)."""
    low_open: bool = False
    """``low`` itself is not allowed (a tolerance or a scale must be positive)."""

    def holds(self, value: float) -> bool:
        """Whether ``value`` (a finite number) lies in the range."""
        above = value > self.low if self.low_open else value >= self.low
        return above and value <= self.high

    def __str__(self) -> str:
        return f"{'(' if self.low_open else '['}{_number(self.low)}, {_number(self.high)}]"


def _number(value: float) -> str:
    """``32``, ``0.5``, ``1000000``: whole numbers without a decimal point or an exponent."""
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


_SEED = Range(0, 2**32 - 1)
"""numpy's seeds."""
_STEPS = Range(1, 1_000_000)
"""Training steps (the paper: 10k; splatfacto's default 30k)."""
_FRAME_SIZE = Range(16, 4096)
"""Generated demo frames in pixels (each frame is ray-cast in memory)."""
_INTERVAL = Range(0, 10_000)
"""Every n-th frame held out (0: none)."""

RANGES: Dict[str, Range] = {
    # --- evaluation (eval, query, prompts, export, benchmark): settings/eval_options.py EvalConfig
    "--n-interp": Range(0, 32),  # the paper ablates 0-3; each step adds top-k - 1 renders per proposal
    "--top-k": Range(1, 100),  # the paper: 15 (Replica), 5 (ScanNet++)
    "--alpha": Range(0, 1, low_open=True),
    "--depth-threshold": Range(0, 10, low_open=True),  # metres; the paper: 0.4 and 0.05
    "--sam-rounds": Range(1, 100),  # the paper and OpenMask3D: 10
    "--sam-points-per-round": Range(1, 100),  # the paper: 5
    "--min-mask-pixels": Range(1, 10_000_000),  # beyond a 4K frame's pixels every view is dropped
    "--proposal-score-min": Range(0, 1),  # Mask3D's scores are in [0, 1]; Open-YOLO 3D: 0.04
    "--proposal-min-points": Range(0, 100_000_000),
    "--proposal-nms-iou": Range(0, 1),  # Open-YOLO 3D: 0.6
    "--proposal-max-count": Range(1, 1_000_000),  # OpenMask3D's Mask3D: 150 queries
    "--proposal-dbscan-eps": Range(0, 100),  # scene units (metres); 0: off; OpenMask3D: 0.95
    # --- CLIP (settings/clip_options.py ClipConfig)
    "--clip.batch-size": Range(1, 4096),
    "--clip.seed": _SEED,
    # --- query, prompts
    "--top": Range(1, 100_000),
    "--highlight": Range(1, 100_000),
    "--max-proposals": Range(1, 1_000_000),
    # --- benchmark, demo
    "--steps": _STEPS,
    "--save-every": _STEPS,
    "--report-prompts": Range(0, 64),
    "--workers": Range(1, 256),
    "--slurm.gpus-per-job": Range(0, 16),
    "--slurm.cpus-per-job": Range(1, 1024),
    "--slurm.mem-gb": Range(0, 16_384, low_open=True),
    "--slurm.time-min": Range(1, 43_200),  # 30 days
    "--slurm.array-parallelism": Range(1, 100_000),
    "--width": _FRAME_SIZE,
    "--height": _FRAME_SIZE,
    "--eval-interval": _INTERVAL,
    "--seed": _SEED,
    # --- demo-scene (demo/generate.py DemoSceneConfig)
    "--num-frames": Range(2, 10_000),
    "--hfov-deg": Range(10, 150),
    "--room-spacing": Range(0.002, 0.5),  # metres
    "--object-spacing": Range(0.002, 0.5),
    "--texture-spacing": Range(0.002, 0.06),  # the smallest photo (0.48 m high) keeps a few texels inside its border
    "--min-object-vertices": Range(0, 100_000),
    "--jpeg-quality": Range(1, 100),
    "--eval-every": Range(1, 10_000),
    # --- the dataparsers (ns-train nvsmask3d <dataparser> ...; datasets/*/dataparser.py)
    "--intrinsics-size": Range(1, 65_536),  # each of width and height, in pixels
    "--frame-stride": Range(1, 10_000),
    "--depth-scale": Range(0, 1_000_000, low_open=True),  # depth PNG values per metre (ScanNet 1000, Replica 6553.5)
    "--depth-unit-scale-factor": Range(0, 1_000, low_open=True),  # metres per depth unit (nerfstudio: 0.001)
    "--downscale-factor": Range(1, 64),
    "--voxel-size": Range(0, 1, low_open=True),  # scene units (metres but for a capture in an arbitrary unit)
    "--fusion-pixel-stride": Range(1, 64),
    "--fusion-max-depth": Range(0, 1_000, low_open=True),  # metres
    "--scene-box-margin": Range(0, 100),  # metres
    # --- nvsmask3d-capture's built-in proposal generator (data/geometric_proposals.py GeometricProposalConfig)
    "--generator.max-planes": Range(0, 64),
    "--generator.min-plane-fraction": Range(0, 1, low_open=True),
    "--generator.plane-distance": Range(0, 10, low_open=True),  # scene units (metres)
    "--generator.ransac-iterations": Range(1, 10_000),  # 300 by default; each scores a sample of the points
    "--generator.cluster-radius": Range(0, 10, low_open=True),
    "--generator.min-cluster-points": Range(1, 10_000_000),
    "--generator.max-cluster-fraction": Range(0, 1, low_open=True),
    "--generator.seed": _SEED,
}
"""Every numeric option's allowed range, by its flag."""


def flag_name(field_name: str, prefix: str = "--") -> str:
    """The flag of an options dataclass field: ``n_interp`` -> ``--n-interp`` (tyro's spelling)."""
    return prefix + field_name.replace("_", "-")


def _shown(value: Any) -> str:
    if isinstance(value, (tuple, list)):
        return " ".join(str(v) for v in value)
    return str(value)


def check_option(flag: str, value: Any) -> None:
    """``value`` (None: unset, nothing to check; a tuple: every element) within the range :data:`RANGES` holds for
    ``flag``; else one UserInputError line naming the option, the value and the range. A flag without a range is
    not checked."""
    allowed = RANGES.get(flag)
    if allowed is None or value is None:
        return
    values = value if isinstance(value, (tuple, list)) else (value,)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise UserInputError(f"{flag} must be a number in {allowed}, got {_shown(value)}")
        if not (math.isfinite(v) and allowed.holds(v)):
            raise UserInputError(f"{flag} must be in {allowed}, got {_shown(value)}")


def check_options(options: Any, prefix: str = "--") -> None:
    """Check every field of an options dataclass that :data:`RANGES` names (see :func:`check_option`), and those
    of the options dataclasses nested in it: under their field's prefix (``clip`` -> ``--clip.batch-size``), or
    under this one where the field omits its prefix on the command line (tyro's ``OmitArgPrefixes``, as the
    evaluation settings are declared)."""
    for f in dataclasses.fields(options):
        value = getattr(options, f.name, None)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            # The annotation is a string (postponed evaluation): the marker is found in its text.
            inner = prefix if "OmitArgPrefixes" in str(f.type) else f"{flag_name(f.name, prefix)}."
            check_options(value, inner)
        else:
            check_option(flag_name(f.name, prefix), value)
