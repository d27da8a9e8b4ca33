"""nerfstudio's Trainer for ``ns-train nvsmask3d``: a run never writes over another run's checkpoints, checkpoints
appear whole or not at all, and Ctrl-C is one line.

* A fresh run (no ``--load-dir`` / ``--load-checkpoint``) whose checkpoint folder already holds ``step-*.ckpt``
  files (the same ``--output-dir``, experiment and ``--timestamp`` as an earlier run) is refused before its
  ``config.yml`` is written and before any training: one ``error:`` line naming the folder and the fix, exit 2.
* One writer per run folder: the run's lock file (``.nvsmask3d-writer.json``: pid, host, start time;
  :func:`nvsmask3d.data.ownership.take_run_lock`) is taken before ``config.yml`` is written; while another live
  process holds it, the run is refused in one ``error:`` line (exit 2) and writes nothing. A lock whose process is
  gone is taken over; the lock is released when training ends (or the process exits).
* Checkpoints are written in a staging folder beside the checkpoint folder and renamed into place, so an
  interrupted save never leaves a truncated ``step-*.ckpt``; ``save_only_latest_checkpoint`` removes only the
  checkpoints this run wrote (and the one it resumed from), never another run's.
* A dataparser that writes no nvsmask3d scene metadata (nerfstudio's colmap, nerfstudio-data, ...) is refused
  before anything is written or parsed, in one line naming the nvsmask3d dataparsers; the files an nvsmask3d
  dataparser derives (fused clouds, depth caches, generated proposals) go under ``<output-dir>/<experiment>/``
  unless its cache folder is set.
* Resuming reads the checkpoint as data only (torch's ``weights_only``, with numpy numbers allowed: nerfstudio's
  schedulers store them); a checkpoint holding pickled objects is one ``error:`` line, exit 2, never unpickled.
* The loss and metrics each step hands to nerfstudio's writer are detached once back-propagated, so logging them
  prints no torch warning (``float()`` of a tensor that requires grad).
* Ctrl-C while setting up or training prints one line (the step reached, the last complete checkpoint or none)
  and exits 130, instead of nerfstudio's KeyboardInterrupt traceback.

``config.yml`` files of older runs name nerfstudio's own ``TrainerConfig`` / ``Trainer``; they still load (nothing
here changes the fields).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Literal, NoReturn, Optional, Set, Tuple, Type

from nerfstudio.engine.trainer import Trainer, TrainerConfig
from nerfstudio.utils.decorators import check_main_thread
from rich.markup import escape
from torch import Tensor

from nvsmask3d.console import CONSOLE, UserInputError, print_error
from nvsmask3d.data.io import DiskFullError, free_bytes, full_disk_cause, staging_directory
from nvsmask3d.data.ownership import holds_run_lock, release_run_lock, take_run_lock
from nvsmask3d.data.untrusted import allow_numpy_in_checkpoints, refused_torch_load
from nvsmask3d.datasets.base import SceneDataParser
from nvsmask3d.settings.ranges import check_options

# Every nerfstudio command imports this module (through the plugin's method config) before it loads a checkpoint.
allow_numpy_in_checkpoints()

STAGING_PREFIX = ".saving-"
"""Name prefix of the folder a checkpoint is written in before it is renamed into the checkpoint folder."""
COMMAND = "ns-train nvsmask3d"
"""The writer a run lock names."""


def checkpoints_in(folder: Optional[Path]) -> List[Path]:
    """The ``step-*.ckpt`` files of a checkpoint folder, lowest step first (none when it does not exist)."""
    if folder is None or not Path(folder).is_dir():
        return []
    return sorted(Path(folder).glob("step-*.ckpt"))


def dataparser_name(parser) -> str:
    """The name ``ns-train`` gives a dataparser config (its subcommand), else its class name."""
    from nerfstudio.configs.dataparser_configs import all_dataparsers

    return next((name for name, config in all_dataparsers.items() if type(config) is type(parser)), type(parser).__name__)


def scene_dataparser_names() -> List[str]:
    """The ``ns-train`` names of the dataparsers that write nvsmask3d scene metadata (plugins' included)."""
    from nerfstudio.configs.dataparser_configs import all_dataparsers

    def ours(config) -> bool:
        target = getattr(config, "_target", None)
        return isinstance(target, type) and issubclass(target, SceneDataParser)

    return sorted(name for name, config in all_dataparsers.items() if ours(config))


def _refuse(err: UserInputError) -> NoReturn:
    """The one ``error:`` line and exit status 2 of every refused input (as the ``nvsmask3d`` command does)."""
    print_error(err)
    raise SystemExit(2) from None


def _remove_stale_staging(checkpoint_dir: Optional[Path]) -> None:
    """Remove the staging folders a killed save left beside a checkpoint folder."""
    if checkpoint_dir is None or not Path(checkpoint_dir).parent.is_dir():
        return
    for stale in Path(checkpoint_dir).parent.glob(STAGING_PREFIX + "*"):
        shutil.rmtree(stale, ignore_errors=True)


@dataclass
class NVSMask3DTrainerConfig(TrainerConfig):
    """nerfstudio's ``TrainerConfig`` with :class:`NVSMask3DTrainer` as its target."""

    _target: Type = field(default_factory=lambda: NVSMask3DTrainer)
    """Target class to instantiate."""

    def resumes(self) -> bool:
        """Whether the run continues from a checkpoint (``--load-dir`` or ``--load-checkpoint``)."""
        return self.load_dir is not None or self.load_checkpoint is not None

    def set_experiment_name(self) -> None:
        """nerfstudio names the experiment after the top-level ``--data``; given to the dataparser instead
        (``ns-train nvsmask3d nvsmask3d-capture --data capture``), the run is named after the dataparser's scene
        (``--sequence``, else the data folder), not ``unnamed``."""
        parser = self.pipeline.datamanager.dataparser
        top_level = self.data or self.pipeline.datamanager.data  # ns-train copies --data to the datamanager
        if self.experiment_name is None and top_level is None and hasattr(parser, "data"):
            data = Path(parser.data)
            scene = getattr(parser, "sequence", None) or (data.parent if data.suffix else data).name
            self.experiment_name = str(scene) or None
        super().set_experiment_name()

    def check_dataparser(self) -> None:
        """Raise :class:`UserInputError` for a dataparser that writes no nvsmask3d scene metadata (nothing after
        training could read the run); point the dataparser's cache folder, when unset, under ``--output-dir``."""
        parser = self.pipeline.datamanager.dataparser
        target = getattr(parser, "_target", None)
        if not (isinstance(target, type) and issubclass(target, SceneDataParser)):
            ours = ", ".join(scene_dataparser_names())
            raise UserInputError(
                f"ns-train nvsmask3d: the dataparser {dataparser_name(parser)} writes no nvsmask3d scene metadata, so "
                f"eval, query and the viewer could not read the run; use one of {ours} (your own capture: "
                "ns-train nvsmask3d nvsmask3d-capture --data <ns-process-data folder>)"
            )
        check_options(parser)  # its numeric options in their ranges, before config.yml is written
        cache_field = getattr(parser, "cache_dir_field", None)
        if cache_field is not None and getattr(parser, cache_field) is None:
            self.set_experiment_name()
            setattr(parser, cache_field, Path(self.output_dir) / str(self.experiment_name))

    def check_fresh_run(self) -> None:
        """Raise :class:`UserInputError` for a model option out of its range, or when the run would write over
        another run's checkpoints: its checkpoint folder already holds ``step-*.ckpt`` files and it does not resume
        from a checkpoint."""
        self.check_dataparser()
        validate = getattr(self.pipeline.model, "validate", None)  # the nvsmask3d model's option ranges
        if validate is not None:
            validate()
        self.check_no_checkpoints()

    def check_no_checkpoints(self) -> None:
        """Raise :class:`UserInputError` when a fresh run's checkpoint folder holds checkpoints already."""
        if self.resumes():
            return
        ckpt_dir = self.get_checkpoint_dir()
        found = checkpoints_in(ckpt_dir)
        if found:
            raise UserInputError(
                f"{ckpt_dir} already holds {found[-1].name} of an earlier run, which training again would replace: "
                f"resume it with --load-dir {ckpt_dir}, or pick another --timestamp, or remove {self.get_base_dir()}"
            )

    def take_lock(self, accept_parent: bool = False) -> None:
        """Become the run folder's one writer (:func:`~nvsmask3d.data.ownership.take_run_lock`), then check again,
        under the lock, that no other run's checkpoints are there; either refusal is one line and exit 2, and a
        run folder created for the lock alone is removed again."""
        base = self.get_base_dir()
        created = [p for p in (base, *base.parents) if not p.exists()]
        try:
            take_run_lock(base, COMMAND, accept_parent=accept_parent)
            self.check_no_checkpoints()  # a run that ended between the first check and the lock
        except UserInputError as err:
            release_run_lock(base)
            for folder in created:  # deepest first; only while empty
                try:
                    folder.rmdir()
                except OSError:
                    break
            _refuse(err)

    def save_config(self) -> None:
        """Write ``config.yml`` (nerfstudio's), after refusing a run that would replace another run's checkpoints
        (so the earlier run's ``config.yml`` is left as it was) or that another live process writes (the run lock,
        taken here before anything is written)."""
        try:
            self.check_fresh_run()
        except UserInputError as err:
            _refuse(err)
        self.take_lock()
        super().save_config()


_FULL_AFTER_WRITE_FAILED = 64 << 20
"""Free bytes under which a failed checkpoint write is taken for a full disk (torch's zip writer reports a failed
write as "file write failed", without the errno)."""


def _disk_full(err: BaseException, folder: Path) -> bool:
    """Whether a checkpoint save failed for want of space: an ENOSPC/EDQUOT behind ``err``, or torch's zip writer's
    failed write with the disk (nearly) full."""
    if full_disk_cause(err) is not None:
        return True
    free = free_bytes(folder)
    return "write failed" in str(err) and free is not None and free < _FULL_AFTER_WRITE_FAILED


def _detached(value):
    """``value`` detached when it is a tensor, else unchanged (metrics hold plain numbers too)."""
    return value.detach() if isinstance(value, Tensor) else value


class NVSMask3DTrainer(Trainer):
    """nerfstudio's ``Trainer`` that refuses to replace another run's checkpoints, saves atomically and turns
    Ctrl-C into one line and exit status 130."""

    config: NVSMask3DTrainerConfig

    def __init__(self, config: TrainerConfig, local_rank: int = 0, world_size: int = 1) -> None:
        # Callers that skip save_config (in-process training) are checked here, before any set-up; with save_config
        # the lock is this process's (or, for DDP ranks, the launcher's) already.
        if isinstance(config, NVSMask3DTrainerConfig):
            try:
                config.check_fresh_run()
            except UserInputError as err:
                _refuse(err)
            if local_rank == 0:
                config.take_lock(accept_parent=world_size > 1)
        self._written: Set[Path] = set()  # the checkpoints this run wrote (and resumed from): save-only-latest's
        super().__init__(config, local_rank=local_rank, world_size=world_size)

    def _release(self) -> None:
        """Give the run lock up (when this process holds it): training has ended, one way or another."""
        base = self.base_dir if hasattr(self, "base_dir") else self.config.get_base_dir()
        if holds_run_lock(base):
            release_run_lock(base)

    def setup(self, test_mode: Literal["test", "val", "inference"] = "val") -> None:
        if self.local_rank == 0:
            _remove_stale_staging(self.checkpoint_dir)
            _remove_stale_staging(self.config.load_dir)
        try:
            super().setup(test_mode=test_mode)
        except KeyboardInterrupt:
            self._release()
            self._interrupted()
        except BaseException:
            self._release()
            raise

    def _load_checkpoint(self) -> None:
        """nerfstudio's resume; its ``torch.load`` reads the checkpoint as data only (torch's default), and a file
        holding more (pickled objects) is one ``error:`` line naming it, exit 2, instead of a traceback."""
        try:
            super()._load_checkpoint()
        except Exception as err:  # noqa: BLE001 - only a refused load is reworded; the rest propagates
            refused = refused_torch_load(err)
            if refused is None:
                raise
            _refuse(UserInputError(
                f"{self._resumed_checkpoint()}: this checkpoint holds {refused}, not loaded for safety; "
                f"resume from a checkpoint that ns-train nvsmask3d wrote"
            ))
        resumes = self.config.load_dir is not None or self.config.load_checkpoint is not None
        resumed = self._resumed_checkpoint() if resumes else None
        if resumed is not None and Path(resumed).parent.resolve() == Path(self.checkpoint_dir).resolve():
            self._written.add(Path(self.checkpoint_dir) / Path(resumed).name)  # this run's own, continued

    def _resumed_checkpoint(self) -> Optional[Path]:
        """The checkpoint nerfstudio resumes from: --load-checkpoint, or --load-step / the latest in --load-dir."""
        if self.config.load_checkpoint is not None:
            return self.config.load_checkpoint
        if self.config.load_step is not None:
            return Path(self.config.load_dir) / f"step-{self.config.load_step:09d}.ckpt"
        found = checkpoints_in(self.config.load_dir)
        return found[-1] if found else self.config.load_dir

    def train_iteration(self, step: int) -> Tuple[Tensor, Dict[str, Tensor], Dict[str, Tensor]]:
        """nerfstudio's step (forward, backward, optimiser step), with the loss and metrics it hands to the writer
        detached: they were already back-propagated, and the writer's ``float()`` of a tensor that still
        requires grad prints torch's "Converting a tensor with requires_grad=True to a scalar" warning on every
        logged step. Training is unchanged (the values are the same numbers)."""
        loss, loss_dict, metrics_dict = super().train_iteration(step)
        return _detached(loss), {k: _detached(v) for k, v in loss_dict.items()}, \
            {k: _detached(v) for k, v in metrics_dict.items()}

    def train(self) -> None:
        try:
            super().train()
        except KeyboardInterrupt:
            self._interrupted()
        finally:
            self._release()

    def _train_complete_viewer(self) -> None:
        # After training, the viewer waits for Ctrl-C: that ends the run normally, with every checkpoint written.
        try:
            super()._train_complete_viewer()
        except KeyboardInterrupt:
            CONSOLE.print(f"viewer closed; training had finished: {escape(self._on_disk())}", soft_wrap=True,
                          highlight=False)

    def _on_disk(self) -> str:
        """What the run has on disk to resume from, in words."""
        latest = checkpoints_in(self.checkpoint_dir)
        if not latest:
            return "no checkpoint was written"
        return f"the last complete checkpoint is {latest[-1]} (resume with --load-dir {self.checkpoint_dir})"

    def _interrupted(self) -> NoReturn:
        """The one line of a Ctrl-C, then exit status 130 (a SystemExit, so nerfstudio prints no traceback)."""
        line = f"interrupted at step {self.step}: {self._on_disk()}"
        CONSOLE.print(f"[bold yellow]{escape(line)}[/bold yellow]", soft_wrap=True, highlight=False)
        raise SystemExit(130) from None

    @check_main_thread
    def save_checkpoint(self, step: int) -> None:
        """nerfstudio's checkpoint, written in a staging folder beside the checkpoint folder (same filesystem), flushed to disk and renamed into
        place: a reader (or a resumed run) never sees a half-written ``step-*.ckpt``. With
        ``save_only_latest_checkpoint`` the older ones are removed only once the new one is in place."""
        final_dir = self.checkpoint_dir
        final_dir.mkdir(parents=True, exist_ok=True)
        # Staged beside the checkpoint folder, not in it: nerfstudio reads every name in that folder as a step, so
        # a staging folder left there by a killed save would break loading the run (``ns-eval``, ``nvsmask3d eval``).
        with staging_directory(final_dir.parent, STAGING_PREFIX) as staging:
            self.checkpoint_dir = staging
            try:
                super().save_checkpoint(step)
            except (OSError, RuntimeError) as err:
                if _disk_full(err, staging):  # one line naming the folder; the staging folder goes with it
                    raise DiskFullError(final_dir, option="--output-dir") from None
                raise
            finally:
                self.checkpoint_dir = final_dir
            (written,) = staging.glob("*.ckpt")
            with open(written, "rb") as handle:
                os.fsync(handle.fileno())
            target = final_dir / written.name
            os.replace(written, target)
        self._written.add(target)
        if self.config.save_only_latest_checkpoint:  # only this run's: never another run's checkpoints
            for old in sorted(self._written - {target}):
                old.unlink(missing_ok=True)
            self._written = {target}
