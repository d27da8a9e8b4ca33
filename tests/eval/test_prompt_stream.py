"""PromptStream: prompt batches encoded as they come give the features of one call over their concatenation, in
order, with the encoder called on runs of a multiple of the granule (so a CLIP batch size dividing it sees the
chunks of one call); on CUDA the encoder's own stream gives the same features."""

from __future__ import annotations

import pytest
import torch

from nvsmask3d.eval.labelling import PromptStream, encode_stream
from nvsmask3d.nvs.prompts import PromptBatch


class ChunkedEncoder:
    """An encoder that, like ClipEncoder, encodes in chunks of ``batch_size`` and records each chunk's size; its
    features depend on the chunk a prompt falls in (the chunk's mean), so a changed chunking shows."""

    embedding_dim = 5

    def __init__(self, batch_size: int) -> None:
        self.batch_size, self.chunks, self.calls = batch_size, [], []
        self.projection = torch.randn(3 * 4 * 4, 5, generator=torch.Generator().manual_seed(0))

    def encode_prompts(self, batch: PromptBatch) -> torch.Tensor:
        self.calls.append(len(batch))
        out = []
        for start in range(0, len(batch), self.batch_size):
            x = batch.images[start : start + self.batch_size].flatten(1)
            self.chunks.append(x.shape[0])
            out.append(x @ self.projection.to(x) + x.mean() + batch.instance[start : start + self.batch_size, None])
        return torch.cat(out) if out else torch.zeros(0, 5, device=batch.images.device)


def batches(sizes, device="cpu", seed=0):
    g = torch.Generator().manual_seed(seed)
    out, first = [], 0
    for n in sizes:
        b = PromptBatch.empty(4, device=device)
        images = torch.rand(n, 3, 4, 4, generator=g).to(device)
        ids = torch.arange(first, first + n, device=device)
        out.append(PromptBatch(images, ids % 3 == 0, ids // 4, ids, ids * 0, ids * 0 + 2, b.dropped_instance,
                               b.dropped_camera, b.dropped_is_interpolated))
        first += n
    return out


@pytest.mark.parametrize("sizes", [[5, 0, 17, 3, 40, 1], [16, 16], [3], [], [0, 0]])
@pytest.mark.parametrize("granule", [8, 16, 1024])
def test_stream_gives_the_features_of_one_call(sizes, granule) -> None:
    parts = batches(sizes)
    whole = ChunkedEncoder(8)
    if parts:
        ref = whole.encode_prompts(PromptBatch.cat(parts))
    else:
        ref = torch.zeros(0, 5)
    enc = ChunkedEncoder(8)
    (feats, is_interp, instance, camera), built, clip = encode_stream(enc, iter(parts), granule)
    assert torch.equal(feats, ref) and feats.dtype == torch.float32 and feats.device.type == "cpu"
    assert enc.chunks == whole.chunks  # the chunks of one call
    assert all(n % granule == 0 for n in enc.calls[:-1]) and sum(enc.calls) == sum(sizes)
    if parts:
        cat = PromptBatch.cat(parts)
        assert torch.equal(is_interp, cat.is_interpolated) and torch.equal(instance, cat.instance)
        assert torch.equal(camera, cat.camera)
    else:
        assert is_interp.shape == instance.shape == camera.shape == (0,)
    assert built >= 0 and clip >= 0


def test_stream_holds_fewer_than_a_granule_waiting() -> None:
    stream = PromptStream(ChunkedEncoder(4), granule=8)
    for b in batches([5, 2, 9, 30]):
        stream.add(b)
        assert stream._num_pending < 8
    assert stream.finish()[0].shape == (46, 5)
    with pytest.raises(ValueError, match="granule"):
        PromptStream(ChunkedEncoder(4), granule=0)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_side_stream_encoding_equals_the_current_stream() -> None:
    """Encoding on a second CUDA stream (overlapping the next batch's building) gives the features of the current
    stream, also when the next batches are written into the memory the previous ones freed."""
    parts = batches([37, 64, 5, 130, 11], device="cuda")
    ref, *_ = encode_stream(ChunkedEncoder(16), [b for b in parts], 32, overlap=False)[0]

    def building():
        for b in batches([37, 64, 5, 130, 11], device="cuda"):
            torch.cuda._sleep(1_000_000)  # a slow writer on the caller's stream: CLIP's stream must wait for it
            yield b
            del b

    got, *_ = encode_stream(ChunkedEncoder(16), building(), 32, overlap=True)[0]
    assert torch.equal(got, ref)
