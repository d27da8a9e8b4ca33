"""The ``nvsmask3d`` command: one console script with tyro subcommands.

Every subcommand module imports only its options at module top (torch, nerfstudio and open_clip where its
``main`` runs), so ``nvsmask3d --help`` and ``nvsmask3d ap`` start without them (tests/scripts/test_startup.py)."""

from __future__ import annotations

import sys
from typing import Union

import tyro
from rich.markup import escape
from typing_extensions import Annotated

from nvsmask3d.console import CONSOLE, UserInputError, print_error, print_interrupted
from nvsmask3d.data.io import full_disk_reported
from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene
from nvsmask3d.scripts.benchmark import Benchmark
from nvsmask3d.scripts.checks import check_output_dir, forget_created_folders, remove_created_folders
from nvsmask3d.scripts.demo import Demo
from nvsmask3d.scripts.eval import Eval
from nvsmask3d.scripts.export_labels import Export
from nvsmask3d.scripts.prompts import Prompts
from nvsmask3d.scripts.query import Query
from nvsmask3d.scripts.run_scene import RunScene
from nvsmask3d.scripts.score import AP
from nvsmask3d.settings.ranges import check_options


def _demo_scene(config: DemoSceneConfig) -> None:
    check_output_dir(config.output, "--output")
    with full_disk_reported(config.output, option="--output"):  # a failed scene leaves nothing (staged)
        path = generate_demo_scene(config)
    CONSOLE.print(f"Demo scene written to {escape(str(path))}")
    CONSOLE.print(f"Train on it: ns-train nvsmask3d --data {escape(str(path))}")


Commands = Union[
    Annotated[DemoSceneConfig, tyro.conf.subcommand("demo-scene", description="Write the embedded synthetic demo scene (OpenYOLO3D Replica layout).")],
    Annotated[Demo, tyro.conf.subcommand("demo", description="Make the demo scene, train nvsmask3d on it and report held-out PSNR.")],
    Annotated[RunScene, tyro.conf.subcommand("run", description="Train nvsmask3d on one scene, label its proposals with CLIP and export them, in one command.")],
    Annotated[Eval, tyro.conf.subcommand("eval", description="Label the proposals of trained scenes with CLIP and score them (AP, AP50, AP25).")],
    Annotated[Export, tyro.conf.subcommand("export", description="Write trained scenes as PLYs coloured by instance and by predicted class, a legend and a class-coloured splat PLY.")],
    Annotated[Query, tyro.conf.subcommand("query", description="Rank a trained scene's proposals by a free-text query and write them as a coloured PLY.")],
    Annotated[Prompts, tyro.conf.subcommand("prompts", description="Save per-proposal contact sheets of the views and hard visual prompts of a trained scene.")],
    Annotated[Benchmark, tyro.conf.subcommand("benchmark", description="Train and evaluate every scene of a dataset over a grid of settings (locally or on SLURM) and write the paper's tables.")],
    Annotated[AP, tyro.conf.subcommand("ap", description="Score saved predictions with the ScanNet benchmark protocol (AP, AP50, AP25).")],
]


def run(command) -> None:
    """Run a parsed subcommand; a user's mistake becomes one red line and exit status 2, Ctrl-C one line and
    status 130. Either way the folders the output checks created are removed again while still empty
    (:func:`~nvsmask3d.scripts.checks.remove_created_folders`), so a refused run leaves none behind."""
    forget_created_folders()
    try:
        check_options(command)  # every numeric option within its range, before any work (nvsmask3d.settings.ranges)
        if isinstance(command, DemoSceneConfig):
            _demo_scene(command)
        else:
            command.main()
    except UserInputError as err:
        remove_created_folders()
        print_error(err)
        sys.exit(2)
    except KeyboardInterrupt:
        remove_created_folders()
        print_interrupted()
        sys.exit(130)
    finally:
        forget_created_folders()


def entrypoint() -> None:
    tyro.extras.set_accent_color("bright_yellow")
    run(tyro.cli(Commands, args=sys.argv[1:]))


if __name__ == "__main__":
    entrypoint()
