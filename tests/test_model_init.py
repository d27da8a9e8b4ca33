"""The model's initial scales: scipy's k-d tree gives splatfacto's scikit-learn k-NN distances."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nvsmask3d.model import knn_distances


def _sklearn_distances(points: torch.Tensor, k: int) -> np.ndarray:
    """splatfacto's ``k_nearest_sklearn`` distances."""
    from sklearn.neighbors import NearestNeighbors

    x = points.numpy()
    distances, _ = NearestNeighbors(n_neighbors=k + 1, algorithm="auto", metric="euclidean").fit(x).kneighbors(x)
    return distances[:, 1:].astype(np.float32)


@pytest.mark.parametrize("n,k,seed", [(2000, 3, 0), (500, 3, 1), (4, 3, 2), (2, 1, 3), (3, 2, 4)])
def test_knn_distances_are_sklearn_distances(n, k, seed) -> None:
    g = torch.Generator().manual_seed(seed)
    points = torch.rand(n, 3, generator=g) * 4 - 2
    if n > 10:
        points[n // 2:n // 2 + 5] = points[:5]  # duplicates: a distance of 0
    ours = knn_distances(points, k)
    assert ours.dtype == torch.float32 and ours.shape == (n, k)
    assert np.allclose(ours.numpy(), _sklearn_distances(points, k), rtol=0, atol=1e-6)


def test_initial_scales_are_splatfacto_scales() -> None:
    from nerfstudio.data.scene_box import SceneBox

    from nvsmask3d.model import NVSMask3DModelConfig

    g = torch.Generator().manual_seed(5)
    xyz = torch.rand(3000, 3, generator=g) * 2 - 1
    xyz[100:110] = xyz[:10]
    rgb = (torch.rand(3000, 3, generator=g) * 255).to(torch.uint8)
    config = NVSMask3DModelConfig(rasterizer="torch")
    model = config.setup(
        scene_box=SceneBox(torch.tensor([[-5.0, -5, -5], [5, 5, 5]])), num_train_data=1, seed_points=(xyz, rgb)
    )
    avg = torch.from_numpy(_sklearn_distances(xyz, 3)).mean(dim=-1, keepdim=True).clamp_min(config.min_init_scale)
    assert torch.allclose(model.scales.data, torch.log(avg.repeat(1, 3)), rtol=0, atol=1e-6)
