"""Offline detected once: with the weights missing from the local caches and the hub out of reach, LPIPS and the demo
say so in one line each and go straight to their fallback, with no download or connection attempt."""

from __future__ import annotations

import json
import re
import socket
import time
from pathlib import Path
from typing import List

import pytest
import torch

from nvsmask3d.eval.report import RANDOM_WEIGHTS_WARNING

LPIPS_OFFLINE = ("LPIPS is unavailable: the AlexNet weights are not in the torch hub cache ({weights}) and "
                 "download.pytorch.org cannot be reached (offline); reporting NaN. Put the weights there to enable it.")


@pytest.fixture
def no_network(monkeypatch) -> List[str]:
    """Record (and refuse) every connection, name lookup and download attempt (torch hub's download under
    torchvision's weights loader, huggingface_hub's, open_clip's); returns the record."""
    import huggingface_hub
    import open_clip

    attempts: List[str] = []

    def refused(what):
        def call(*args, **_kwargs):
            attempts.append(f"{what}{args[:2]}")
            raise OSError(f"{what}: no network in this test")
        return call

    monkeypatch.setattr(socket, "create_connection", refused("create_connection"))
    monkeypatch.setattr(socket, "getaddrinfo", refused("getaddrinfo"))
    monkeypatch.setattr(socket.socket, "connect", refused("connect"))
    monkeypatch.setattr(torch.hub, "download_url_to_file", refused("torch.hub.download_url_to_file"))
    monkeypatch.setattr(huggingface_hub, "hf_hub_download", refused("hf_hub_download"))
    monkeypatch.setattr(open_clip.pretrained, "download_pretrained", refused("open_clip download_pretrained"))
    return attempts


@pytest.fixture
def empty_caches(monkeypatch, tmp_path: Path) -> Path:
    """An empty torch hub cache and no remembered offline decision; returns the hub folder."""
    from nvsmask3d import offline
    from nvsmask3d.features import clip

    hub = tmp_path / "torch_hub"
    monkeypatch.setattr(torch.hub, "_hub_dir", str(hub))
    monkeypatch.setattr(offline, "_UNREACHABLE", {})
    monkeypatch.setattr(clip, "_OFFLINE", {})
    return hub


def _lines(capsys) -> List[str]:
    out = capsys.readouterr()
    return [line for line in (out.out + out.err).splitlines() if line.strip()]


def test_lpips_offline_is_nan_at_once_in_one_line(monkeypatch, capsys, no_network, empty_caches: Path) -> None:
    from nvsmask3d.model import LazyLPIPS

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    a, b = torch.rand(1, 3, 16, 16), torch.rand(1, 3, 16, 16)
    lpips = LazyLPIPS()
    capsys.readouterr()
    t0 = time.perf_counter()
    values = [lpips(a, b), lpips(b, a)]
    assert time.perf_counter() - t0 < 5.0
    assert all(torch.isnan(v) for v in values)
    weights = empty_caches / "checkpoints" / "alexnet-owt-7be5be79.pth"
    assert _lines(capsys) == [LPIPS_OFFLINE.format(weights=weights)]
    assert no_network == []
    assert not weights.exists()


def test_lpips_unreachable_host_is_tried_once_per_process(monkeypatch, capsys, no_network, empty_caches: Path) -> None:
    from nvsmask3d.model import LazyLPIPS

    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    a, b = torch.rand(1, 3, 16, 16), torch.rand(1, 3, 16, 16)
    capsys.readouterr()
    assert torch.isnan(LazyLPIPS()(a, b)) and torch.isnan(LazyLPIPS()(a, b))  # two models, e.g. train and eval
    line = LPIPS_OFFLINE.format(weights=empty_caches / "checkpoints" / "alexnet-owt-7be5be79.pth")
    assert _lines(capsys) == [line, line]
    assert no_network == ["create_connection(('download.pytorch.org', 443),)"]


def test_lpips_with_cached_weights_does_not_ask_the_network(monkeypatch, capsys, no_network,
                                                            empty_caches: Path) -> None:
    """A weights file in the cache is used as it is (here a broken one: one line naming it, NaN), even offline."""
    from nvsmask3d.model import LazyLPIPS

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    weights = empty_caches / "checkpoints" / "alexnet-owt-7be5be79.pth"
    weights.parent.mkdir(parents=True)
    weights.write_bytes(b"not a checkpoint")
    capsys.readouterr()
    assert torch.isnan(LazyLPIPS()(torch.rand(1, 3, 16, 16), torch.rand(1, 3, 16, 16)))
    (line,) = _lines(capsys)
    assert line.startswith("LPIPS is unavailable (UnpicklingError: ")
    assert line.endswith(f"); reporting NaN. Put the AlexNet weights in the torch hub cache ({weights}) to enable it.")
    assert no_network == []
    assert weights.read_bytes() == b"not a checkpoint"


@pytest.mark.slow
def test_demo_offline_makes_no_network_attempt(cli, monkeypatch, no_network, empty_caches: Path, tiny_clip_args,
                                               tmp_path: Path) -> None:
    """``nvsmask3d demo`` offline: each missing weight is one notice (LPIPS once; CLIP's tag, then the random-weight
    fallback), nothing retries or downloads, and the run completes with its results."""
    from nvsmask3d.features.clip import TINY_TEST_MODEL

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    out = tmp_path / "outputs"
    r = cli("demo", "--data", tmp_path / "data", "--output-dir", out, "--steps", "2", "--width", "32",
            "--rasterizer", "torch", "--clip.cache-dir", tmp_path / "clip_cache", "--offline-clip-model",
            TINY_TEST_MODEL)
    assert r.code == 0, r.text[-3000:]
    assert no_network == []
    weights = empty_caches / "checkpoints" / "alexnet-owt-7be5be79.pth"
    assert [line for line in r.lines if "LPIPS" in line] == [LPIPS_OFFLINE.format(weights=weights)]
    assert not [line for line in r.lines if re.search(r"(?i)\bretr(y|ies|ying)\b|downloading", line)]
    (results,) = out.glob("demo/nvsmask3d/*/results.json")
    assert json.loads(results.read_text())["warning"] == RANDOM_WEIGHTS_WARNING
    assert not weights.exists()
