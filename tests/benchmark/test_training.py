"""The training step's nerfstudio trainer options."""

from __future__ import annotations

import pytest

from nvsmask3d.benchmark.training import apply_train_args, train_args_to_cli
from nvsmask3d.console import UserInputError


def test_train_args_become_nerfstudio_options() -> None:
    from nvsmask3d.method_configs import make_trainer_config

    assert train_args_to_cli(["pipeline.datamanager.camera-res-scale-factor=0.5", "--mixed-precision"]) == [
        "--pipeline.datamanager.camera-res-scale-factor", "0.5", "--mixed-precision"]
    config = apply_train_args(make_trainer_config(100), ["pipeline.datamanager.camera-res-scale-factor=0.5",
                                                         "pipeline.model.sh-degree=1", "steps-per-save=7"])
    assert config.pipeline.datamanager.camera_res_scale_factor == 0.5
    assert config.pipeline.model.sh_degree == 1 and config.steps_per_save == 7 and config.max_num_iterations == 100
    with pytest.raises(UserInputError, match="not valid nerfstudio trainer options"):
        apply_train_args(make_trainer_config(100), ["pipeline.no-such-option=1"])
    with pytest.raises(UserInputError, match="expected KEY=VALUE"):
        train_args_to_cli(["=3"])
